//! π0's preprocessing around its network, as lerobot 0.6.1's `make_pi0_pre_post_processors`
//! does it: π0.5's [`Pipeline`] (cameras into their slots, the state normalised, the actions
//! un-normalised and made absolute) with π0's prompt — the task as given with a newline
//! appended (`Pi0NewLineProcessor`), tokenized by lerobot's `TokenizerProcessorStep` (BOS,
//! right-padded to `tokenizer_max_length`), no state in it — and the normalised state
//! zero-padded to `max_state_dim` (`PI0Policy.prepare_state`) as the state token's input.

use vla_core::family::{preprocess_error, Observation};
use vla_core::{PolicyError, Result};
use vla_pi05::{ActionExpert, Pipeline};
use vla_preprocess::PreprocessError;

use crate::inputs::Pi0Inputs;
use crate::model::Pi0;

/// lerobot's `Pi0NewLineProcessor`: the task with `"\n"` appended unless it ends with one.
/// An empty (or blank) task is refused: lerobot would condition on a lone newline, which is
/// never what the operator meant.
pub fn pi0_prompt(task: &str) -> Result<String> {
    if task.trim().is_empty() {
        return Err(preprocess_error(PreprocessError::EmptyPrompt));
    }
    Ok(if task.ends_with('\n') {
        task.to_string()
    } else {
        format!("{task}\n")
    })
}

/// An observation as π0's inputs (see the module doc).
pub(crate) fn prepare(
    model: &Pi0,
    pipeline: &Pipeline,
    observation: &Observation,
) -> Result<(Pi0Inputs, Vec<String>)> {
    let max_state_dim = model.config().max_state_dim;
    let mut state = pipeline.normalized_state(observation)?;
    if state.len() > max_state_dim {
        return Err(PolicyError::Input(format!(
            "state has {} values, this checkpoint takes at most max_state_dim = {max_state_dim}",
            state.len()
        )));
    }
    state.resize(max_state_dim, 0.0);
    let tokenized = pipeline
        .tokenizer()
        .encode_raw(&pi0_prompt(&observation.prompt)?)
        .map_err(preprocess_error)?;
    let (prefix, warnings) = pipeline.prefix(observation, &model.core().device, tokenized)?;
    Ok((Pi0Inputs { prefix, state }, warnings))
}

#[cfg(test)]
mod tests {
    use super::pi0_prompt;

    #[test]
    fn the_prompt_gets_one_newline_and_a_blank_one_is_refused() {
        assert_eq!(
            pi0_prompt("pick up the cube").unwrap(),
            "pick up the cube\n"
        );
        assert_eq!(pi0_prompt("stack\n").unwrap(), "stack\n");
        let e = pi0_prompt(" \n ").unwrap_err().to_string();
        assert!(e.to_lowercase().contains("empty"), "{e}");
    }
}
