//! The action queue, keyed by timestep as lerobot's async client keys it:
//! contiguous timesteps `front … front + len − 1`, one action row each.

use std::collections::VecDeque;

use crate::realtime::config::Overlap;

/// Queued actions; timesteps are contiguous because every merge leaves the
/// non-stale tail of one contiguous chunk.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct TimedQueue {
    /// Timestep of the front row.
    front: usize,
    rows: VecDeque<Vec<f32>>,
}

impl TimedQueue {
    pub(crate) fn len(&self) -> usize {
        self.rows.len()
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Take the front action and its timestep.
    pub(crate) fn pop(&mut self) -> Option<(usize, Vec<f32>)> {
        let row = self.rows.pop_front()?;
        let timestep = self.front;
        self.front += 1;
        Some((timestep, row))
    }

    /// The queued rows, front first.
    pub(crate) fn rows(&self) -> impl Iterator<Item = &[f32]> {
        self.rows.iter().map(Vec::as_slice)
    }

    fn get(&self, timestep: usize) -> Option<&[f32]> {
        let offset = timestep.checked_sub(self.front)?;
        self.rows.get(offset).map(Vec::as_slice)
    }

    /// lerobot's `_aggregate_action_queues`: chunk row `i` has timestep
    /// `obs_timestep + i`; rows whose timestep is already executed
    /// (`≤ latest_executed`) are dropped; a timestep also in the queue gets
    /// `overlap.combine(old, new)`, one only in the chunk gets `new`; queue
    /// rows the chunk does not cover are discarded (lerobot builds the new
    /// queue from the incoming actions only). Returns the number of stale rows
    /// dropped, i.e. the chunk's first executed index.
    pub(crate) fn merge(
        &mut self,
        chunk: &[f32],
        action_dim: usize,
        obs_timestep: usize,
        latest_executed: Option<usize>,
        overlap: Overlap,
    ) -> usize {
        let p = chunk.len() / action_dim.max(1);
        let stale = latest_executed
            .map_or(0, |latest| (latest + 1).saturating_sub(obs_timestep))
            .min(p);
        let mut rows = VecDeque::with_capacity(p - stale);
        for (i, new) in chunk.chunks_exact(action_dim).enumerate().skip(stale) {
            let row = match self.get(obs_timestep + i) {
                Some(old) => old
                    .iter()
                    .zip(new)
                    .map(|(&o, &n)| overlap.combine(o, n))
                    .collect(),
                None => new.to_vec(),
            };
            rows.push_back(row);
        }
        self.front = obs_timestep + stale;
        self.rows = rows;
        stale
    }
}
