//! The π0 network: π0.5's core ([`PiCore`]: the PaliGemma prefix, the Gemma action expert —
//! here with plain RMSNorm) and π0's projections around it (`state_proj`, `action_in_proj`,
//! `action_time_mlp_in` / `_out`, `action_out_proj`).

use std::path::Path;

use candle_core::Device;
use candle_nn::VarBuilder;
use vla_backbone::linear::Linear;
use vla_core::{Precision, Result};
use vla_pi05::PiCore;

use crate::config::{PI0_NAMES, PI0_TYPE};

/// The family's name, as users see it.
pub const FAMILY_NAME: &str = "π0";

/// Its config, device and prefix-pass count are the core's ([`vla_pi05::ActionExpert::core`]).
pub struct Pi0 {
    pub(crate) core: PiCore,
    pub(crate) state_proj: Linear,
    pub(crate) action_in_proj: Linear,
    pub(crate) action_time_mlp_in: Linear,
    pub(crate) action_time_mlp_out: Linear,
    pub(crate) action_out_proj: Linear,
}

impl Pi0 {
    /// Loads a lerobot π0 checkpoint directory (`save_pretrained`'s `model.` names, or none).
    pub fn load(dir: &Path, precision: Precision, device: &Device) -> Result<Self> {
        PiCore::load(dir, &PI0_TYPE, &PI0_NAMES, precision, device, Self::build)
    }

    fn build(core: PiCore, vb: &VarBuilder) -> Result<Self> {
        let (cfg, w) = (&core.cfg, core.cfg.expert.width);
        // lerobot's loader renames π0.5-style `time_mlp_*` to `action_time_mlp_*` for π0
        // (`_fix_pytorch_state_dict_keys`): a file may hold either name. With neither, the
        // error names π0's own.
        let mlp = |name: &str| {
            let renamed = vb.pp(name);
            match name.strip_prefix("action_").map(|old| vb.pp(old)) {
                Some(old)
                    if !renamed.contains_tensor("weight") && old.contains_tensor("weight") =>
                {
                    old
                }
                _ => renamed,
            }
        };
        Ok(Self {
            state_proj: Linear::load(cfg.max_state_dim, w, vb.pp("state_proj"))?,
            action_in_proj: Linear::load(cfg.max_action_dim, w, vb.pp("action_in_proj"))?,
            action_time_mlp_in: Linear::load(2 * w, w, mlp("action_time_mlp_in"))?,
            action_time_mlp_out: Linear::load(w, w, mlp("action_time_mlp_out"))?,
            action_out_proj: Linear::load(w, cfg.max_action_dim, vb.pp("action_out_proj"))?,
            core,
        })
    }
}
