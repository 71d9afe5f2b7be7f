//! The real-time chunking options of `vla infer` and `vla serve` (lerobot's `RTCConfig`
//! defaults), and the remainder file `vla infer --rtc-prefix` reads.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use vla_core::rtc::{
    RtcSettings, Schedule, DEFAULT_EXECUTION_HORIZON, DEFAULT_MAX_GUIDANCE_WEIGHT,
};

use crate::npy;

/// How RTC shapes its guidance, whenever a remainder is given.
#[derive(clap::Args, Debug, Clone)]
pub struct RtcArgs {
    /// RTC: lerobot's execution_horizon, the rows of the remainder guided (clamped to its
    /// length).
    #[arg(long, value_name = "H", default_value_t = DEFAULT_EXECUTION_HORIZON)]
    pub rtc_horizon: usize,
    /// RTC: how the guidance falls over the remainder's rows: zeros | ones | linear | exp.
    #[arg(long, value_name = "SCHEDULE", default_value_t = Schedule::Linear)]
    pub rtc_schedule: Schedule,
    /// RTC: the cap β on the guidance weight.
    #[arg(long, value_name = "W", default_value_t = DEFAULT_MAX_GUIDANCE_WEIGHT, value_parser = parse_guidance)]
    pub rtc_max_guidance: f64,
}

impl RtcArgs {
    pub fn settings(&self) -> RtcSettings {
        RtcSettings {
            execution_horizon: self.rtc_horizon,
            schedule: self.rtc_schedule,
            max_guidance_weight: self.rtc_max_guidance,
        }
    }
}

fn parse_guidance(text: &str) -> std::result::Result<f64, String> {
    match text.parse::<f64>() {
        Ok(w) if w.is_finite() && w >= 0.0 => Ok(w),
        _ => Err(format!("`{text}` is not a finite number ≥ 0")),
    }
}

/// `--rtc-prefix PREV.npy --rtc-delay D`: the previous chunk's unexecuted actions.
#[derive(clap::Args, Debug, Clone)]
pub struct RemainderArgs {
    /// RTC: the previous chunk's unexecuted remainder, (rows, A) float32 .npy in the space
    /// `vla infer` reports actions in: the model's with --inputs (A = action_dim or the
    /// model's action width), the robot's units with --image/--prompt/--state.
    #[arg(long, value_name = "PREV.npy", requires = "rtc_delay")]
    pub rtc_prefix: Option<PathBuf>,
    /// RTC: actions of the remainder that will have run when this chunk arrives.
    #[arg(long, value_name = "D", requires = "rtc_prefix")]
    pub rtc_delay: Option<usize>,
}

impl RemainderArgs {
    /// The remainder file and the delay, when `--rtc-prefix` was given (clap makes the two
    /// flags come together).
    pub fn read(
        &self,
        max_rows: usize,
        max_width: usize,
    ) -> Result<Option<(RemainderFile, usize)>> {
        match (&self.rtc_prefix, self.rtc_delay) {
            (Some(path), Some(delay)) => Ok(Some((
                RemainderFile::read(path, max_rows, max_width)?,
                delay,
            ))),
            _ => Ok(None),
        }
    }
}

/// A remainder read from its file: rows × width values, finite, at most `max_rows` ×
/// `max_width`.
pub struct RemainderFile {
    pub path: PathBuf,
    pub rows: usize,
    pub width: usize,
    pub values: Vec<f32>,
}

impl RemainderFile {
    pub fn read(path: &Path, max_rows: usize, max_width: usize) -> Result<Self> {
        let array = npy::read(path)?;
        let (rows, width) = match array.shape.as_slice() {
            [rows, width] => (*rows, *width),
            shape => bail!(
                "{}: the RTC remainder has shape {shape:?}, expected (rows, {max_width}) with at most {max_rows} rows",
                path.display()
            ),
        };
        if rows == 0 || rows > max_rows || width == 0 || width > max_width {
            bail!(
                "{}: the RTC remainder is {rows} × {width}: expected 1 to {max_rows} rows (the chunk) of at most {max_width} actions",
                path.display()
            );
        }
        if let Some(i) = array.data.iter().position(|v| !v.is_finite()) {
            bail!(
                "{}: the RTC remainder holds a non-finite value at row {}, column {}",
                path.display(),
                i / width,
                i % width
            );
        }
        Ok(Self {
            path: path.to_path_buf(),
            rows,
            width,
            values: array.data,
        })
    }
}
