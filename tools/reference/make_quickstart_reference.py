#!/usr/bin/env python
"""lerobot's output for the README's quick-start command, the reference of
crates/cli/tests/infer_demo.rs::readme_quick_start_runs_the_trained_policy.

The command (weights/mw-push-v3-s4/example.json holds the prompt and state):

    vla infer --model weights/mw-push-v3-s4 --image weights/mw-push-v3-s4/example.png \
        --prompt "push the puck to the goal" --state=<example.json's state> --json \
        [--noise tests/fixtures/quickstart/noise.npy]

What lerobot 0.6.1 is given is exactly what `vla infer` is given:

* the checkpoint, loaded by lerobot itself: `PI05Policy.from_pretrained(dir)` (sizes from
  config.json's "architecture" through pi05_ref.patched_sizes) and
  `make_pre_post_processors(config, pretrained_path=dir)`, i.e. the checkpoint's own
  policy_preprocessor.json (batch, QUANTILES normaliser) and policy_postprocessor.json
  (unnormaliser). The saved preprocessor stops before the prompt; the two steps lerobot's
  `make_pi05_pre_post_processors` puts after the normaliser are appended as it orders them:
  `Pi05PrepareStateTokenizerProcessorStep` (the normalised state as 256 bins in the prompt) and
  `TokenizerProcessorStep` (right padding to tokenizer_max_length) on the checkpoint's
  tokenizer.json (the tokenizer the policy was trained with, tools/eval/train.py, and the one
  `vla` finds in the checkpoint directory).
* the frame: example.png as uint8 HWC -> `prepare_observation_for_inference` -> the
  checkpoint's only camera, observation.images.base_0_rgb (`vla infer --image PATH` without a
  CAMERA= name fills the checkpoint's cameras in order, so slot 0 = base_0_rgb). The PNG is
  56×56, the model's resolution, so neither lerobot nor vla resizes it.
* the state: example.json's decimals as float32 (what `--state` parses them to).
* the noise: a seeded N(0, 1) draw, (chunk 16, max_action_dim 32) f32, written to
  tests/fixtures/quickstart/noise.npy and passed to `predict_action_chunk(noise=...)`.

Saved in tests/fixtures/quickstart/reference.json:

* `actions` (16 × 4): `postprocessor(predict_action_chunk(...))`, the robot's units;
* `attention`: the action expert's self-attention at denoising step 2 (AutoHorizon's default
  capture step, crates/horizon AutoHorizonConfig::DEFAULT_CAPTURE_STEP), captured with
  make_parity_fixture.ExpertAttentionCapture (a wrapper of transformers' eager attention that
  lerobot's expert calls): the post-softmax probabilities of the 16 action queries over the 16
  action keys, averaged over the expert's layers and heads (16 × 16), not renormalised;
* `autohorizon`: the horizon of tools/reference/autohorizon_ref.py (Alg. 1 written from the
  paper, not the engine's code) on that capture, with q = 0.9, τ = 0.3, and its margins;
* `float64`: the same run with the model and inputs in float64, and how far lerobot's float32
  actions are from it (the precision floor of any float32 engine).

  /work/venv/ref/bin/python tools/reference/make_quickstart_reference.py
"""
from __future__ import annotations

import argparse
import copy
import json
import re
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

import autohorizon_ref  # noqa: E402
from make_parity_fixture import ExpertAttentionCapture  # noqa: E402
from make_rtc_fixtures import dtype_guard, float32_becomes, to_float64_model  # noqa: E402
from pi05_ref import patched_sizes, read_checkpoint_config  # noqa: E402

MODEL = ROOT / "weights/mw-push-v3-s4"
OUT = ROOT / "tests/fixtures/quickstart"
CAMERA = "observation.images.base_0_rgb"
NOISE_SEED = 0


def load_lerobot(ckpt: Path):
    """PI05Policy and its pipelines as lerobot loads them from the checkpoint directory."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy
    from lerobot.policies.pi05.processor_pi05 import Pi05PrepareStateTokenizerProcessorStep
    from lerobot.processor import NormalizerProcessorStep, TokenizerProcessorStep
    from transformers import PreTrainedTokenizerFast

    config, arch = read_checkpoint_config(ckpt)
    config.device = "cpu"
    with patched_sizes(arch):
        policy = PI05Policy.from_pretrained(ckpt, config=config)
    policy.eval()
    pre, post = make_pre_post_processors(config, pretrained_path=str(ckpt))
    names = [type(s).__name__ for s in pre.steps]
    assert isinstance(pre.steps[-1], NormalizerProcessorStep), names  # the saved pipeline ends here
    tok = PreTrainedTokenizerFast(tokenizer_file=str(ckpt / "tokenizer.json"), pad_token="<pad>",
                                  bos_token="<bos>", eos_token="<eos>", unk_token="<unk>")
    pre.steps = list(pre.steps) + [
        Pi05PrepareStateTokenizerProcessorStep(max_state_dim=config.max_state_dim),
        TokenizerProcessorStep(tokenizer=tok, max_length=config.tokenizer_max_length,
                               padding_side="right", padding="max_length"),
    ]
    return policy, pre, post, config


def observation(frame: np.ndarray, state: np.ndarray, prompt: str):
    from lerobot.policies.utils import prepare_observation_for_inference

    obs = {CAMERA: frame.copy(), "observation.state": state.copy()}
    return prepare_observation_for_inference(obs, torch.device("cpu"), task=prompt)


def f32_list(a):
    """float32 values as the shortest decimals that read back to the same float32."""
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 0:
        return float(np.format_float_positional(a, unique=True, trim="-")) if np.isfinite(a) else float(a)
    return [f32_list(x) for x in a]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=MODEL)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    import lerobot
    import transformers

    example = json.loads((a.model / "example.json").read_text())
    prompt = example["prompt"]
    state = np.asarray(example["state"], dtype=np.float32)
    frame = np.asarray(Image.open(a.model / "example.png").convert("RGB"))
    policy, pre, post, config = load_lerobot(a.model)
    p, width = config.chunk_size, config.max_action_dim
    assert frame.shape[:2] == tuple(config.image_resolution), frame.shape  # no resize on either side
    step = autohorizon_ref.DEFAULT_CAPTURE_STEP
    assert step < config.num_inference_steps

    noise = np.random.default_rng(NOISE_SEED).standard_normal((p, width)).astype(np.float32)
    a.out.mkdir(parents=True, exist_ok=True)
    np.save(a.out / "noise.npy", noise)

    batch = pre(observation(frame, state, prompt))
    tokens = batch["observation.language.tokens"]
    mask = batch["observation.language.attention_mask"].bool()
    tok_text = pre.steps[-1].input_tokenizer.decode(tokens[0][mask[0]])
    cap = ExpertAttentionCapture(policy.model, {step})
    with torch.no_grad(), cap:
        raw = policy.predict_action_chunk(batch, noise=torch.from_numpy(noise)[None].clone())
    assert cap.calls == config.num_inference_steps * cap.n_layers, cap.calls
    with torch.no_grad():
        plain = policy.predict_action_chunk(batch, noise=torch.from_numpy(noise)[None].clone())
    assert torch.equal(plain, raw), "the capture changed the actions"
    actions = post(raw)[0].float().numpy()
    assert actions.shape == (p, config.output_features["action"].shape[0]), actions.shape
    assert np.isfinite(actions).all()

    full, steps = cap.stacked()                   # (captured steps, layers, heads, p, keys), batch 0
    assert steps == [step]
    full = full[0].numpy()                        # (layers, heads, p, keys)
    keys = full.shape[-1]
    n_img = (config.image_resolution[0] // policy.model.paligemma_with_expert.paligemma.config.vision_config.patch_size) ** 2
    assert keys == n_img + config.tokenizer_max_length + p, keys
    block = full[..., keys - p:]                  # action queries × action keys
    ah = autohorizon_ref.autohorizon(autohorizon_ref.matrix_from_capture(full),
                                     autohorizon_ref.DEFAULT_Q, autohorizon_ref.DEFAULT_TAU)
    # The stored mean action block alone gives the same result (the prefix keys never enter, C1).
    mean_block = block.astype(np.float64).mean(axis=(0, 1))
    ah_block = autohorizon_ref.autohorizon(mean_block, autohorizon_ref.DEFAULT_Q, autohorizon_ref.DEFAULT_TAU)
    assert [ah_block[k] for k in ("horizon", "forward", "backward")] == [ah[k] for k in ("horizon", "forward", "backward")]

    # float64: the same lerobot code with every hard-coded float32 mapped to float64 and the f32
    # weights upcast (make_rtc_fixtures.float32_becomes / to_float64_model / dtype_guard), same
    # tokens, frame and noise; unnormalised in f64 by the postprocessor's own stats.
    model64 = to_float64_model(copy.deepcopy(policy.model))
    pol64 = copy.deepcopy(policy)
    pol64.model = model64
    b64 = {k: (v.to(torch.float64) if torch.is_tensor(v) and v.is_floating_point() else v) for k, v in batch.items()}
    with torch.no_grad(), float32_becomes(torch.float64):
        hooks, bad = dtype_guard(model64, torch.float64)
        raw64 = pol64.predict_action_chunk(b64, noise=torch.from_numpy(noise.astype(np.float64))[None])
        for h in hooks:
            h.remove()
    assert not bad, f"float32 leaked in the float64 run: {bad[:5]}"
    assert raw64.dtype == torch.float64
    stats = post.steps[0]._tensor_stats["action"]  # noqa: SLF001
    q01, q99 = stats["q01"].double().numpy(), stats["q99"].double().numpy()
    assert (q99 != q01).all()
    act64 = (raw64[0].numpy() + 1.0) * (q99 - q01) / 2.0 + q01   # lerobot's QUANTILES inverse
    f32_vs_f64 = float(np.abs(actions.astype(np.float64) - act64).max())

    mg = margins_json(autohorizon_ref.margins(ah))
    ref = {
        "about": "lerobot's output for the README's quick-start command (see make_quickstart_reference.py)",
        "command": "vla infer --model weights/mw-push-v3-s4 --image weights/mw-push-v3-s4/example.png "
                   "--prompt <prompt> --state=<state> --json --noise tests/fixtures/quickstart/noise.npy",
        "versions": {"lerobot": lerobot.__version__, "torch": torch.__version__,
                     "transformers": transformers.__version__, "numpy": np.__version__},
        "model": "weights/mw-push-v3-s4",
        "image": "weights/mw-push-v3-s4/example.png",
        "camera": CAMERA,
        "prompt": prompt,
        "state": example["state"],
        "tokenized_prompt": tok_text,
        "noise": {"file": "noise.npy", "rng": "numpy.random.default_rng(seed).standard_normal(shape), float32",
                  "seed": NOISE_SEED, "shape": [p, width]},
        "actions": f32_list(actions),
        "capture_step": step,
        "attention": {
            "layout": "(action queries, action keys): lerobot's post-softmax probabilities at "
                      "denoising step capture_step, action queries over the last p of the "
                      f"{keys} keys (vision {n_img}, tokens {config.tokenizer_max_length}, actions {p}), "
                      f"averaged over the {block.shape[0]} expert layers and {block.shape[1]} heads "
                      "(f64 mean of the f32 capture), not renormalised: Alg. 1's input before C1's row division",
            "shape": [p, p],
            "values": [[float(x) for x in row] for row in mean_block],
        },
        "autohorizon": {
            "implementation": "tools/reference/autohorizon_ref.py (Alg. 1 from the paper's text)",
            "q": ah["q"], "tau": ah["tau"],
            "horizon": ah["horizon"], "forward": ah["forward"], "backward": ah["backward"],
            "entropy_quantile": ah["entropy_quantile"],
            "low_entropy_rows": [int(i) for i in np.flatnonzero(ah["low_entropy"])],
            "forward_mu": [float(x) for x in ah["forward_pass"]["mu"]],
            "backward_mu": [float(x) for x in ah["backward_pass"]["mu"]],
            "margins": mg,
        },
        "float64": {
            "actions": [[float(x) for x in row] for row in act64],
            "max_abs_f32_minus_f64": f32_vs_f64,
        },
    }
    text = json.dumps(ref, indent=1, ensure_ascii=False)
    # One line per innermost list of numbers (a row of actions or attention).
    text = re.sub(r"\[\s+([-+0-9.eE,\s]+?)\s+\]", lambda m: "[" + re.sub(r",\s+", ", ", m.group(1)) + "]", text)
    assert json.loads(text) == ref
    (a.out / "reference.json").write_text(text + "\n")
    print(f"tokens: {tok_text!r}")
    print(f"actions {actions.shape}: |a| max {np.abs(actions).max():.4f}; "
          f"lerobot f32 vs f64 max |Δ| {f32_vs_f64:.3e}")
    print(f"autohorizon_ref: N = {ah['horizon']} (N_f {ah['forward']}, N_b {ah['backward']}); margins {mg}")
    print(f"wrote {a.out / 'reference.json'} and {a.out / 'noise.npy'}")


def margins_json(m):
    return {k: (margins_json(v) if isinstance(v, dict) else float(v)) for k, v in m.items()}


if __name__ == "__main__":
    main()
