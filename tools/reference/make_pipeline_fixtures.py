#!/usr/bin/env python
"""Two tiny checkpoints, each laid out and run end to end the way its producer does:
raw camera frames of other sizes, a task, a raw state -> actions in the robot's units.

tests/fixtures/lerobot_pipeline/ (lerobot >= 0.5.1 fine-tune)
    checkpoint/   PI05Policy.save_pretrained + make_pi05_pre_post_processors(...).save_pretrained:
                  cameras `top, wrist_right, a_front` (not alphabetical), QUANTILES stats,
                  use_relative_actions with the gripper kept absolute, no tokenizer file (the
                  preprocessor names google/paligemma-3b-pt-224, as lerobot writes it)
    tokenizer.json the small Gemma-like test tokenizer standing in for PaliGemma's
    frames:        top.png (40x31), a_front.png (23x57); wrist_right is not given
    reference.safetensors  noise, actions (lerobot's pipeline: prepare_observation_for_inference
                  -> preprocessor -> PI05Policy.predict_action_chunk(noise) -> postprocessor)
tests/fixtures/pi05_base_layout/ (laid out like lerobot/pi05_base)
    checkpoint/   lerobot's config.json and processors (no stats: the normaliser has no
                  state_file), weights written by safetensors.torch.save_model(PI05Pytorch):
                  names without "model.", the tied embedding as lm_head only, f32; no tokenizer
    frames:        base.png (40x31)
    reference.safetensors  noise, actions from lerobot's OWN loading of that directory
                  (PI05Policy.from_pretrained, which re-ties the embedding and adds "model.",
                  and PolicyProcessorPipeline.from_pretrained), then its pipeline as above
tests/fixtures/lerobot_bf16_mixed/ the same, as a lerobot bf16 fine-tune: lerobot's own bf16
                  cast (vision path and norms stay f32) saved by save_pretrained; reference in f32
tests/fixtures/openpi_pipeline/ (openpi PyTorch conversion of a pi05_libero-like model)
    checkpoint/   safetensors.torch.save_model(PI05Pytorch) (openpi's converter call: names
                  without "model.", the tied embedding kept as lm_head only), the converter's
                  5-field config.json (+ "architecture" for the tiny sizes), assets/<robot>/
                  norm_stats.json for two robots (openpi's serialisation), paligemma_tokenizer.model
    frames:        base.png (40x31), wrist.png (50x36); right wrist not given
    reference.safetensors  noise, actions: openpi's transforms (openpi_client resize_with_pad,
                  Normalize quantile, PaligemmaTokenizer.tokenize with discrete_state_input=False,
                  the model (lerobot's port of openpi's PI0Pytorch), Unnormalize quantile, the
                  output transform's crop to the robot's action dim)

openpi imports jax at module level, which does not install here: its functions are taken from
its source files (a fetched snapshot) with `ast` and executed unchanged.

Run (venv: lerobot 0.6.1 + sentencepiece==0.2.1):
  OPENPI=/work/.mirror/Physical-Intelligence+openpi/repo
  for f in src/openpi/models/tokenizer.py src/openpi/transforms.py packages/openpi-client/src/openpi_client/image_tools.py; do
      git -C $OPENPI show HEAD:$f > /tmp/openpi_$(basename $f); done
  python tools/reference/make_pipeline_fixtures.py --openpi-src /tmp
"""
from __future__ import annotations

import argparse
import ast
import json
import shutil
import sys
import textwrap
from pathlib import Path
from unittest import mock

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))

from make_parity_fixture import TINY_ARCHITECTURE, randomize_  # noqa: E402
from pi05_ref import build_policy, patched_sizes, read_checkpoint_config  # noqa: E402

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature  # noqa: E402
from lerobot.policies.pi05.configuration_pi05 import PI05Config  # noqa: E402
from lerobot.policies.pi05.processor_pi05 import make_pi05_pre_post_processors  # noqa: E402
from lerobot.policies.utils import prepare_observation_for_inference  # noqa: E402
from safetensors.torch import save_file, save_model  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
FIX = ROOT / "tests/fixtures"
PRE_FIX = ROOT / "crates/preprocess/tests/fixtures"
TASK = "put the_red block\nin the bowl  "


def source_of(path: Path, *names: str) -> str:
    text = path.read_text()
    nodes = ast.parse(text).body
    node = None
    for name in names:
        node = next(n for n in nodes if getattr(n, "name", None) == name)
        nodes = getattr(node, "body", [])
    return textwrap.dedent(ast.get_source_segment(text, node))


def frame(seed: int, w: int, h: int) -> np.ndarray:
    """A smooth frame with detail (gradients + noise), uint8 HWC."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx * 255 / max(w - 1, 1), yy * 255 / max(h - 1, 1), (xx + yy) * 127 / (w + h)], -1)
    return np.clip(base + rng.normal(0, 40, base.shape), 0, 255).astype(np.uint8)


def tiny_policy(config: PI05Config, seed: int, arch: dict = TINY_ARCHITECTURE):
    policy = build_policy(config, arch)
    randomize_(policy.model, seed, 1.5, round_bf16=False)
    pg = policy.model.paligemma_with_expert.paligemma
    pg.lm_head.weight = pg.model.language_model.embed_tokens.weight  # tied, as PaliGemma is
    return policy


def test_tokenizer():
    """The small Gemma-like test tokenizer, as lerobot's TokenizerProcessorStep would load PaliGemma's."""
    from transformers import PreTrainedTokenizerFast

    return PreTrainedTokenizerFast(tokenizer_file=str(PRE_FIX / "tokenizer.json"), pad_token="<pad>",
                                   bos_token="<bos>", eos_token="<eos>", unk_token="<unk>")


def stats_for(dim: int, seed: int, scale: float) -> dict:
    rng = np.random.default_rng(seed)
    q01 = rng.uniform(-2, 0, dim) * scale
    q99 = q01 + rng.uniform(0.5, 3, dim) * scale
    mean, std = (q01 + q99) / 2, (q99 - q01) / 4
    return {"q01": q01, "q99": q99, "mean": mean, "std": std, "min": q01 - 0.1, "max": q99 + 0.1}


def lerobot_pipeline(out: Path):
    ckpt = out / "checkpoint"
    if out.exists():
        shutil.rmtree(out)
    ckpt.mkdir(parents=True)
    size = TINY_ARCHITECTURE["vision"]["image_size"]
    cams = ["top", "wrist_right", "a_front"]
    names = ["shoulder", "elbow", "wrist_flex", "wrist_roll", "gripper"]
    features = {f"observation.images.{c}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)) for c in cams}
    features["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(6,))
    config = PI05Config(
        input_features=features,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(len(names),))},
        chunk_size=12, n_action_steps=12, num_inference_steps=4, image_resolution=(size, size),
        tokenizer_max_length=48, use_relative_actions=True, relative_exclude_joints=["gripper"],
        normalization_mapping={"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.QUANTILES,
                               "ACTION": NormalizationMode.QUANTILES},
        dtype="float32", device="cpu",
    )
    config.action_feature_names = names  # what make_policy fills in from the dataset
    policy = tiny_policy(config, seed=11)
    dataset_stats = {"observation.state": stats_for(6, 1, 1.0), "action": stats_for(len(names), 2, 0.5)}
    dataset_stats = {k: {s: torch.tensor(v, dtype=torch.float32) for s, v in d.items()} for k, d in dataset_stats.items()}
    tok = test_tokenizer()
    # lerobot loads google/paligemma-3b-pt-224 from the hub here; hand it the test tokenizer.
    with mock.patch("transformers.AutoTokenizer.from_pretrained", return_value=tok):
        pre, post = make_pi05_pre_post_processors(config, dataset_stats)
    policy.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)
    cfg = json.loads((ckpt / "config.json").read_text())
    cfg["architecture"] = TINY_ARCHITECTURE
    (ckpt / "config.json").write_text(json.dumps(cfg, indent=4))
    shutil.copy(PRE_FIX / "tokenizer.json", out / "tokenizer.json")

    frames = {"top": frame(1, 40, 31), "a_front": frame(2, 23, 57)}
    for cam, img in frames.items():
        Image.fromarray(img).save(out / f"{cam}.png")
    state = np.array([0.3, -0.7, 1.1, 0.05, -1.4, 0.6], dtype=np.float32)
    obs = {f"observation.images.{c}": img.copy() for c, img in frames.items()}
    obs["observation.state"] = state.copy()
    obs = prepare_observation_for_inference(obs, torch.device("cpu"), task=TASK)
    batch = pre(obs)
    noise = torch.from_numpy(np.random.default_rng(5).standard_normal((1, 12, 32)).astype(np.float32))
    with torch.no_grad():
        actions = policy.predict_action_chunk(batch, noise=noise.clone())
    actions = post(actions)
    save_file({"noise": noise.contiguous(), "actions": actions.float().contiguous(),
               "state": torch.from_numpy(state), "tokens": batch["observation.language.tokens"].to(torch.int64),
               "token_mask": batch["observation.language.attention_mask"].to(torch.int64)},
              str(out / "reference.safetensors"))
    json.dump({"task": TASK, "state": state.tolist(), "cameras_given": list(frames), "actions_shape": list(actions.shape)},
              open(out / "meta.json", "w"), indent=1)
    print("lerobot_pipeline", actions.shape, float(actions.abs().max()))


def pi05_base_layout(out: Path, mixed_bf16: bool = False):
    """mixed_bf16: instead, a lerobot bf16 fine-tune as save_pretrained writes it: lerobot's own
    `to_bfloat16_for_selected_params` cast (bf16 except the vision path and the norms, which stay
    f32), `model.` names; the reference then runs lerobot in float32 on those same values."""
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy
    from lerobot.processor import PolicyProcessorPipeline
    ckpt = out / "checkpoint"
    if out.exists():
        shutil.rmtree(out)
    ckpt.mkdir(parents=True)
    size = TINY_ARCHITECTURE["vision"]["image_size"]
    cams = ["base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb"]
    features = {f"observation.images.{c}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)) for c in cams}
    config = PI05Config(input_features=features,
                        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(32,))},
                        chunk_size=8, n_action_steps=8, num_inference_steps=5, image_resolution=(size, size),
                        tokenizer_max_length=40, dtype="bfloat16" if mixed_bf16 else "float32", device="cpu")
    policy = tiny_policy(config, seed=14 if mixed_bf16 else 13)
    if mixed_bf16:
        policy.model.paligemma_with_expert.to_bfloat16_for_selected_params("bfloat16")
    tok = test_tokenizer()
    with mock.patch("transformers.AutoTokenizer.from_pretrained", return_value=tok):
        pre, post = make_pi05_pre_post_processors(config, None)
    policy.save_pretrained(ckpt)
    if not mixed_bf16:
        save_model(policy.model, str(ckpt / "model.safetensors"))  # PI05Pytorch's own names
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)
    cfg = json.loads((ckpt / "config.json").read_text())
    cfg["architecture"] = TINY_ARCHITECTURE
    (ckpt / "config.json").write_text(json.dumps(cfg, indent=4))
    from safetensors import safe_open

    with safe_open(str(ckpt / "model.safetensors"), framework="pt") as f:
        names = list(f.keys())
        dtypes = {str(f.get_slice(n).get_dtype()) for n in names}
    prefix = "model." if mixed_bf16 else ""
    assert all(n.startswith("model.") == mixed_bf16 for n in names)
    assert prefix + "paligemma_with_expert.paligemma.lm_head.weight" in names
    assert not any(n.endswith("embed_tokens.weight") for n in names)
    assert dtypes == ({"BF16", "F32"} if mixed_bf16 else {"F32"}), dtypes

    # lerobot reads that directory back with its own loaders (in float32 on the stored values).
    config2, arch = read_checkpoint_config(ckpt)
    config2.dtype = "float32"
    with patched_sizes(arch):
        loaded = PI05Policy.from_pretrained(ckpt, config=config2)
    loaded.eval()
    with mock.patch("transformers.AutoTokenizer.from_pretrained", return_value=tok):
        pre2 = PolicyProcessorPipeline.from_pretrained(ckpt, config_filename="policy_preprocessor.json")
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

    post2 = PolicyProcessorPipeline.from_pretrained(ckpt, config_filename="policy_postprocessor.json",
                                                    to_transition=policy_action_to_transition,
                                                    to_output=transition_to_policy_action)
    img = frame(7, 40, 31)
    Image.fromarray(img).save(out / "base.png")
    state = np.array([0.25, -0.5, 0.75, 0.1], dtype=np.float32)
    obs = prepare_observation_for_inference({"observation.images.base_0_rgb": img.copy(), "observation.state": state.copy()},
                                            torch.device("cpu"), task=TASK)
    batch = pre2(obs)
    noise = torch.from_numpy(np.random.default_rng(7).standard_normal((1, 8, 32)).astype(np.float32))
    with torch.no_grad():
        actions = post2(loaded.predict_action_chunk(batch, noise=noise.clone()))
    save_file({"noise": noise.contiguous(), "actions": actions.float().contiguous(), "state": torch.from_numpy(state)},
              str(out / "reference.safetensors"))
    json.dump({"task": TASK, "state": state.tolist(), "cameras_given": ["base_0_rgb"]}, open(out / "meta.json", "w"),
              indent=1)
    print(out.name, actions.shape, float(actions.abs().max()), sorted(dtypes))


def openpi_pipeline(out: Path, src: Path):
    import sentencepiece

    ckpt = out / "checkpoint"
    if out.exists():
        shutil.rmtree(out)
    ckpt.mkdir(parents=True)
    size = TINY_ARCHITECTURE["vision"]["image_size"]
    horizon, max_len = 10, 32
    keys = ["base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb"]
    features = {k: PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)) for k in keys}
    config = PI05Config(input_features=features,
                        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(32,))},
                        chunk_size=horizon, n_action_steps=horizon, num_inference_steps=10,
                        image_resolution=(size, size), tokenizer_max_length=max_len, dtype="float32", device="cpu")
    # The vocabulary must hold the SentencePiece model's 700 pieces.
    arch = {**TINY_ARCHITECTURE, "vlm": {**TINY_ARCHITECTURE["vlm"], "vocab_size": 704}}
    policy = tiny_policy(config, seed=12, arch=arch)
    model = policy.model  # PI05Pytorch: openpi's PI0Pytorch(pi05=True) names
    # examples/convert_jax_model_to_pytorch.py: save_model, then this dict as config.json.
    save_model(model, str(ckpt / "model.safetensors"))
    config_dict = {"action_dim": 32, "action_horizon": horizon, "paligemma_variant": "gemma_2b",
                   "action_expert_variant": "gemma_300m", "precision": "float32"}
    config_dict["architecture"] = arch  # the tiny sizes (the variant names are then unused)
    (ckpt / "config.json").write_text(json.dumps(config_dict, indent=2))
    shutil.copy(PRE_FIX / "spm/bpe_paligemma.model", ckpt / "paligemma_tokenizer.model")

    # openpi.shared.normalize.save: {"norm_stats": {key: {mean, std, q01, q99}}}, indent 2.
    robots = {"libero": (8, 7, 3), "other_robot": (8, 7, 4)}
    chosen = None
    for asset, (sdim, adim, seed) in robots.items():
        st = {"state": stats_for(sdim, seed, 1.0), "actions": stats_for(adim, seed + 10, 0.5)}
        d = ckpt / "assets" / asset
        d.mkdir(parents=True)
        body = {"norm_stats": {k: {s: v[s].astype(np.float32).tolist() for s in ("mean", "std", "q01", "q99")}
                               for k, v in st.items()}}
        (d / "norm_stats.json").write_text(json.dumps(body, indent=2))
        if asset == "libero":
            chosen = {k: {s: np.asarray(v, dtype=np.float32) for s, v in st2.items()}
                      for k, st2 in body["norm_stats"].items()}

    ns = {"np": np, "Image": Image}
    for name in ("resize_with_pad", "_resize_with_pad_pil"):
        exec(source_of(src / "openpi_image_tools.py", name), ns)
    tns = {"np": np}
    for method in ("_normalize_quantile", "_unnormalize_quantile"):
        exec(source_of(src / "openpi_transforms.py", method.startswith("_n") and "Normalize" or "Unnormalize", method), tns)
    tokns = {"np": np, "logging": __import__("logging")}
    exec(source_of(src / "openpi_tokenizer.py", "PaligemmaTokenizer", "tokenize"), tokns)

    class Stats:
        def __init__(self, d):
            self.q01, self.q99 = d["q01"], d["q99"]

    class Tok:
        _max_len = max_len
        _tokenizer = sentencepiece.SentencePieceProcessor(model_file=str(ckpt / "paligemma_tokenizer.model"))

    frames = {"base": frame(3, 40, 31), "wrist": frame(4, 50, 36)}
    for cam, img in frames.items():
        Image.fromarray(img).save(out / f"{cam}.png")
    state = np.array([0.2, -0.4, 0.9, 0.0, -1.1, 0.5, 0.25, -0.3], dtype=np.float32)
    # LiberoInputs -> Normalize -> ResizeImages(224 -> here the model's size) -> TokenizePrompt.
    norm_state = tns["_normalize_quantile"](None, state, Stats(chosen["state"]))
    tokens, mask = tokns["tokenize"](Tok(), TASK, None)  # discrete_state_input=False
    images = []
    for img in (frames["base"], frames["wrist"], np.zeros_like(frames["base"])):
        r = ns["resize_with_pad"](img, size, size)
        images.append(torch.from_numpy(r.astype(np.float32) / 255.0 * 2.0 - 1.0).permute(2, 0, 1)[None])
    img_masks = [torch.tensor([True]), torch.tensor([True]), torch.tensor([False])]
    noise = torch.from_numpy(np.random.default_rng(6).standard_normal((1, horizon, 32)).astype(np.float32))
    with torch.no_grad():
        raw = model.sample_actions(images, img_masks, torch.from_numpy(tokens)[None].long(),
                                   torch.from_numpy(mask)[None], noise=noise.clone())
    unnorm = tns["_unnormalize_quantile"](None, raw[0].numpy().astype(np.float64), Stats(chosen["actions"]))
    actions = np.asarray(unnorm)[:, :7].astype(np.float32)  # LiberoOutputs: the robot's 7 dims
    save_file({"noise": noise.contiguous(), "actions": torch.from_numpy(actions)[None].contiguous(),
               "state": torch.from_numpy(state), "normalized_state": torch.from_numpy(np.asarray(norm_state, np.float32)),
               "tokens": torch.from_numpy(tokens.astype(np.int64))}, str(out / "reference.safetensors"))
    json.dump({"task": TASK, "state": state.tolist(), "asset_id": "libero", "prompt_format": "task-only",
               "cameras_given": {"base_0_rgb": "base.png", "left_wrist_0_rgb": "wrist.png"}},
              open(out / "meta.json", "w"), indent=1)
    print("openpi_pipeline", actions.shape, float(np.abs(actions).max()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--openpi-src", type=Path, required=True, help="folder with openpi_{tokenizer,transforms,image_tools}.py")
    args = ap.parse_args()
    torch.manual_seed(0)
    lerobot_pipeline(FIX / "lerobot_pipeline")
    pi05_base_layout(FIX / "pi05_base_layout")
    pi05_base_layout(FIX / "lerobot_bf16_mixed", mixed_bf16=True)
    openpi_pipeline(FIX / "openpi_pipeline", args.openpi_src)


if __name__ == "__main__":
    main()
