#!/usr/bin/env python
"""Tiny random-weight π0 checkpoints written by lerobot 0.6.1's own save paths, with lerobot's
reference outputs, for the engine's π0 parity tests (crates/pi0/tests/parity.rs).

Each fixture tests/fixtures/<name>/:
    checkpoint/   PI0Policy.save_pretrained (config.json = lerobot's PI0Config + "architecture"
                  for the tiny sizes; model.safetensors with lerobot's "model." names, PaliGemma's
                  embedding tied to lm_head so only lm_head is stored, as save_model keeps it) and
                  make_pi0_pre_post_processors(config, stats).save_pretrained (MEAN_STD stats)
    reference.safetensors  the raw inputs as PI0Pytorch.sample_actions takes them
                  (image0…, image_mask0…, tokens, token_mask, state (1, max_state_dim) f32
                  normalised and zero-padded, noise (1, chunk, max_action_dim)), lerobot's
                  `actions` (1, chunk, max_action_dim), and `attention`: the expert's
                  post-softmax weights of the ACTION queries at every step and layer,
                  (steps, layers, heads, chunk, keys) with keys = every image slot's tokens
                  (masked ones included), every token slot (padding included), the state
                  token, then the actions
    meta.json     sizes, seed, attention statistics, versions
With --pipeline also (the f32 one-camera fixture):
    tokenizer.json the small Gemma-like test tokenizer standing in for PaliGemma's
    <camera>.png  the frames given; pipeline.safetensors: noise, the raw state, and the actions
                  in the robot's units from lerobot's own pipeline (prepare_observation_for_inference
                  -> preprocessor -> PI0Policy.predict_action_chunk(noise) -> postprocessor)

The bf16 fixture is lerobot's bf16 mode (`to_bfloat16_for_selected_params`: bf16 but for the
vision path and the norms) saved by save_pretrained; its reference is lerobot in float32 on the
same (bf16-rounded) values, so both sides compute from identical numbers.

Run (venv /work/venv/ref, see setup.sh): python tools/reference/make_pi0_fixtures.py
"""

from __future__ import annotations

import copy
import json
import platform
import shutil
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))

from make_parity_fixture import ExpertAttentionCapture, make_inputs, randomize_  # noqa: E402
from make_pipeline_fixtures import frame, test_tokenizer  # noqa: E402
from make_rtc_fixtures import dtype_guard, float32_becomes, to_float64_model  # noqa: E402
from pi05_ref import CAMERA_KEYS, check_built_sizes, patched_sizes, read_checkpoint_config  # noqa: E402

from lerobot.configs import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.pi0 import modeling_pi0  # noqa: E402
from lerobot.policies.pi0.configuration_pi0 import PI0Config  # noqa: E402
from lerobot.policies.pi0.modeling_pi0 import PI0Policy  # noqa: E402
from lerobot.policies.pi0.processor_pi0 import make_pi0_pre_post_processors  # noqa: E402
from lerobot.policies.utils import prepare_observation_for_inference  # noqa: E402
from safetensors.torch import save_file  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
FIX = ROOT / "tests/fixtures"

# Small enough for a few hundred KB a fixture; the expert narrower than the VLM (and the state
# and action widths unequal) so that a swapped size cannot pass. The vocabulary covers the test
# tokenizer's 576 pieces.
PI0_ARCHITECTURE = {
    "vlm": dict(width=32, depth=2, mlp_dim=64, num_heads=2, num_kv_heads=1, head_dim=16, vocab_size=640),
    "expert": dict(width=24, depth=2, mlp_dim=48, num_heads=2, num_kv_heads=1, head_dim=16),
    "vision": dict(
        hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2, patch_size=14, image_size=28
    ),
}
TASK = "put the_red block\nin the bowl  "
# Gain of the q/k projections: at 2.0 lerobot's own float32 attention was 2e-5 to 7e-5 from its
# float64 run, which f32 summation-order differences then exceed 1e-5 on; at 1.75 the maxima stay
# far from uniform with the reference's f32 error small.
QK_GAIN = 1.75


def stats(dim: int, seed: int, scale: float) -> dict:
    rng = np.random.default_rng(seed)
    mean = rng.uniform(-1, 1, dim) * scale
    std = rng.uniform(0.3, 2.0, dim) * scale
    return {"mean": mean, "std": std, "min": mean - 3 * std, "max": mean + 3 * std,
            "q01": mean - 2 * std, "q99": mean + 2 * std}


def make_config(n_cameras, chunk, steps, tokens, max_state_dim, state_dim, action_dim, dtype) -> PI0Config:
    size = PI0_ARCHITECTURE["vision"]["image_size"]
    features = {k: PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)) for k in CAMERA_KEYS[:n_cameras]}
    features["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(state_dim,))
    return PI0Config(
        input_features=features,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
        chunk_size=chunk, n_action_steps=chunk, num_inference_steps=steps, max_state_dim=max_state_dim,
        image_resolution=(size, size), tokenizer_max_length=tokens, dtype=dtype, device="cpu",
    )


def build(config: PI0Config, seed: int, bf16: bool) -> PI0Policy:
    with patched_sizes(PI0_ARCHITECTURE, module=modeling_pi0):
        policy = PI0Policy(config)
    check_built_sizes(policy.model, PI0_ARCHITECTURE)
    policy.model.to(torch.float32)
    # Every parameter random, bf16-rounded for bf16, the q/k gain making attention far from
    # uniform (meta.json's per-layer maxima).
    randomize_(policy.model, seed, QK_GAIN, round_bf16=bf16)
    pg = policy.model.paligemma_with_expert.paligemma
    pg.lm_head.weight = pg.model.language_model.embed_tokens.weight  # tied, as PaliGemma is
    policy.eval()
    return policy


def reference_run(model, images, img_masks, tokens, token_mask, state, noise, steps, dtype=torch.float32):
    """sample_actions with every expert layer's attention recorded; dtype float64 runs the same
    lerobot code with every hard-coded float32 mapped to float64 (make_rtc_fixtures)."""
    if dtype == torch.float64:
        model = to_float64_model(model)
    cast = (lambda t: t.to(dtype) if t.is_floating_point() else t)
    cap = ExpertAttentionCapture(model, None)
    with cap, torch.no_grad(), float32_becomes(dtype):
        hooks, bad = dtype_guard(model, dtype)
        actions = model.sample_actions([cast(im.clone()) for im in images], [m.clone() for m in img_masks],
                                       tokens.clone(), token_mask.clone(), cast(state.clone()),
                                       noise=cast(noise.clone()), num_steps=steps)
        for h in hooks:
            h.remove()
    assert not bad, f"{dtype} run computed in another dtype: {bad[:5]}"
    assert actions.dtype == dtype and cap.calls == steps * cap.n_layers, (actions.dtype, cap.calls)
    attention, _ = cap.stacked()  # (steps, layers, heads, 1 + chunk, keys)
    return actions, attention


def reload(ckpt: Path) -> PI0Policy:
    """The saved directory read back by lerobot's own PI0Policy.from_pretrained, in float32: fresh
    rotary and embedding-scale buffers (lerobot's bf16 mode had rounded them) on the stored values."""
    config, arch = read_checkpoint_config(ckpt)
    config.dtype = "float32"
    with patched_sizes(arch, module=modeling_pi0):
        policy = PI0Policy.from_pretrained(ckpt, config=config)
    policy.model.to(torch.float32)
    policy.eval()
    return policy


def make_fixture(name, *, cameras, masked, dtype, seed, chunk=6, steps=5, tokens=12, valid=8,
                 max_state_dim=32, state_dim=8, action_dim=7, pipeline=False):
    out = FIX / name
    if out.exists():
        shutil.rmtree(out)
    ckpt = out / "checkpoint"
    ckpt.mkdir(parents=True)
    bf16 = dtype == "bf16"
    config = make_config(cameras, chunk, steps, tokens, max_state_dim, state_dim, action_dim,
                         "bfloat16" if bf16 else "float32")
    policy = build(config, seed, bf16)
    dataset_stats = {"observation.state": stats(state_dim, seed + 1, 1.0), "action": stats(action_dim, seed + 2, 0.5)}
    dataset_stats = {k: {s: torch.tensor(v, dtype=torch.float32) for s, v in d.items()} for k, d in dataset_stats.items()}
    tok = test_tokenizer()
    # lerobot loads google/paligemma-3b-pt-224 from the hub here; hand it the test tokenizer.
    with mock.patch("transformers.AutoTokenizer.from_pretrained", return_value=tok):
        pre, post = make_pi0_pre_post_processors(config, dataset_stats)
    if bf16:
        policy.model.paligemma_with_expert.to_bfloat16_for_selected_params("bfloat16")
    policy.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["type"] == "pi0", cfg["type"]
    cfg["architecture"] = PI0_ARCHITECTURE
    (ckpt / "config.json").write_text(json.dumps(cfg, indent=4))
    from safetensors import safe_open

    with safe_open(str(ckpt / "model.safetensors"), framework="pt") as f:
        names = list(f.keys())
        dtypes = sorted({str(f.get_slice(n).get_dtype()) for n in names})
    assert all(n.startswith("model.") for n in names)
    assert "model.state_proj.weight" in names and "model.action_time_mlp_in.weight" in names
    assert not any(n.endswith("language_model.embed_tokens.weight") for n in names), "expected the tied lm_head only"
    assert dtypes == (["BF16", "F32"] if bf16 else ["F32"]), dtypes
    # The reference computes in float32 on the stored values, as lerobot loads them.
    policy = reload(ckpt)
    model = policy.model
    images, img_masks, tokens_t, token_mask, noise = make_inputs(
        config, cameras, masked, valid, PI0_ARCHITECTURE["vlm"]["vocab_size"], seed)
    g = torch.Generator().manual_seed(seed + 77)
    state = torch.zeros((1, max_state_dim), dtype=torch.float32)
    state[0, :state_dim] = torch.randn(state_dim, generator=g)  # normalised, zero-padded (pad_vector)
    actions, attention = reference_run(model, images, img_masks, tokens_t, token_mask, state, noise, steps)
    assert torch.isfinite(actions).all() and torch.isfinite(attention).all()
    actions64, attention64 = reference_run(copy.deepcopy(model), images, img_masks, tokens_t, token_mask, state,
                                           noise, steps, torch.float64)
    patches = (PI0_ARCHITECTURE["vision"]["image_size"] // PI0_ARCHITECTURE["vision"]["patch_size"]) ** 2
    prefix_len = cameras * patches + tokens
    assert attention.shape[-2:] == (1 + chunk, prefix_len + 1 + chunk), attention.shape
    # The state query must not see the actions (lerobot's masks): its action columns are 0.
    assert float(attention[..., 0, prefix_len + 1:].abs().max()) == 0.0
    action_rows = attention[..., 1:, :].contiguous()
    float64 = {"lerobot_f32_actions_vs_f64": float((actions.double() - actions64).abs().max()),
               "lerobot_f32_attention_vs_f64": float((action_rows.double() - attention64[..., 1:, :]).abs().max())}
    row_max = action_rows.amax(dim=-1)
    att_stats = {
        "max_weight_per_layer": [round(float(x), 4) for x in row_max.amax(dim=(0, 2, 3))],
        "mean_row_max_per_layer": [round(float(x), 4) for x in row_max.mean(dim=(0, 2, 3))],
        "state_key_mean_weight": round(float(action_rows[..., prefix_len].mean()), 4),
    }
    ref = {}
    for i, (im, m) in enumerate(zip(images, img_masks, strict=True)):
        ref[f"image{i}"] = im.contiguous()
        ref[f"image_mask{i}"] = m.to(torch.uint8)
    ref.update({"tokens": tokens_t.contiguous(), "token_mask": token_mask.to(torch.uint8), "state": state,
                "noise": noise.contiguous(), "actions": actions.float().contiguous(), "attention": action_rows,
                # the float64 run, rounded to f32 for storage
                "actions_f64": actions64.float().contiguous(),
                "attention_f64": attention64[..., 1:, :].float().contiguous()})
    save_file(ref, str(out / "reference.safetensors"))

    meta = {"name": name, "seed": seed, "weights": dtypes, "reference_compute_dtype": "float32",
            "architecture": PI0_ARCHITECTURE, "cameras": cameras, "masked_slots": sorted(masked),
            "token_slots": tokens, "valid_tokens": valid, "chunk_size": chunk, "num_steps": steps,
            "max_state_dim": max_state_dim, "state_dim": state_dim, "action_dim": action_dim,
            "attention_layout": "(steps, expert_layers, heads, chunk, keys) of the action queries; keys = every "
            "image slot's tokens (incl. masked), every token slot (incl. padding), the state token (index "
            f"{prefix_len}), then the chunk's actions",
            "attention": att_stats, "float64": float64}
    if pipeline:
        meta["pipeline"] = run_pipeline(out, policy, pre, post, config, seed)
    import lerobot
    import transformers

    meta["versions"] = {"lerobot": lerobot.__version__, "torch": torch.__version__,
                        "transformers": transformers.__version__, "python": platform.python_version()}
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    print(name, dtypes, "actions |max|", round(float(actions.abs().max()), 3), att_stats, float64)


def run_pipeline(out: Path, policy, pre, post, config, seed) -> dict:
    """lerobot's own pipeline from a frame, the task and a raw state to the robot's units."""
    shutil.copy(ROOT / "crates/preprocess/tests/fixtures/tokenizer.json", out / "tokenizer.json")
    cam = CAMERA_KEYS[0].rsplit(".", 1)[-1]
    img = frame(seed + 3, 40, 31)
    Image.fromarray(img).save(out / f"{cam}.png")
    state_dim = config.input_features["observation.state"].shape[0]
    state = np.random.default_rng(seed + 4).normal(0, 1, state_dim).astype(np.float32)
    obs = prepare_observation_for_inference({CAMERA_KEYS[0]: img.copy(), "observation.state": state.copy()},
                                            torch.device("cpu"), task=TASK)
    batch = pre(obs)
    noise = torch.from_numpy(np.random.default_rng(seed + 5).standard_normal(
        (1, config.chunk_size, config.max_action_dim)).astype(np.float32))
    with torch.no_grad():
        actions = post(policy.predict_action_chunk(batch, noise=noise.clone()))
    save_file({"noise": noise.contiguous(), "actions": actions.float().contiguous(), "state": torch.from_numpy(state),
               "tokens": batch["observation.language.tokens"].to(torch.int64).contiguous(),
               "token_mask": batch["observation.language.attention_mask"].to(torch.int64).contiguous()},
              str(out / "pipeline.safetensors"))
    return {"task": TASK, "camera": cam, "frame": f"{cam}.png", "state": state.tolist(),
            "actions_shape": list(actions.shape)}


def main():
    torch.set_num_threads(1)
    make_fixture("pi0_f32_1cam", cameras=1, masked=set(), dtype="f32", seed=21, tokens=16, valid=9, pipeline=True)
    make_fixture("pi0_f32_3cam_masked", cameras=3, masked={1}, dtype="f32", seed=22, max_state_dim=16, state_dim=6)
    make_fixture("pi0_bf16_2cam", cameras=2, masked=set(), dtype="bf16", seed=23)


if __name__ == "__main__":
    main()
