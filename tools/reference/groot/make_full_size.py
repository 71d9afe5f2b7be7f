#!/usr/bin/env python
"""A full-size random-weight GR00T N1.5 (nvidia/GR00T-N1.5-3B's sizes) and its f32 reference,
computed by lerobot 0.5.1's own classes. Use tools/reference/groot/make_full_size.sh (it takes the
big-memory lock): about 10 GB of RAM, 9 GB of disk.

    $GROOT_PY tools/reference/groot/make_full_size.py --out weights/groot_full_random

The tiny fixture's script (make_groot_fixture.py) with every size set to N1.5-3B's: its Eagle
assets, run-time workarounds, model construction, randomisation and attention recorder are reused
as they are (imported, never copied). What differs, because of the size:
  - the inputs are built directly in the processor's output form (the raw-input contract), not
    through lerobot's processor: 1 camera of 224 × 224 (so no resize), a short task, ~300 tokens.
    Token ids: the chat template's special tokens at Qwen3 / Eagle 2.5's real ids (151643 …,
    <IMG_CONTEXT> = 151669) and the text through the tiny script's small BPE (ids < 340; the
    embeddings are random, so which ids the words get does not matter);
  - only the Isaac-GR00T layout is written (sharded safetensors + index, as save_pretrained
    writes it, 2 GB shards); the saved shards are compared tensor-for-tensor with the model that
    computes the reference (the fresh-model reload of the tiny script would need twice the memory);
  - parameters are not initialised twice: construction skips torch's init, randomize_ draws them;
  - the attention is kept for one step only (`capture_steps`, default the last) to stay small.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_groot_fixture as F  # noqa: E402  (sets the offline cache environment first)

import torch  # noqa: E402

# nvidia/GR00T-N1.5-3B (config.json) and its Eagle 2.5 (lerobot/eagle2hg-processor-groot-n1p5).
# GROOT_FULL_SMOKE=1 keeps the tiny script's sizes (with 32 embodiments and the real vocabulary):
# a quick check of this script's own code path, not a fixture.
SMOKE = os.environ.get("GROOT_FULL_SMOKE") == "1"
if not SMOKE:
    F.VISION = dict(hidden_size=1152, intermediate_size=4304, num_attention_heads=16, num_hidden_layers=27,
                    patch_size=14, image_size=224)
    F.TEXT = dict(hidden_size=2048, intermediate_size=6144, num_attention_heads=16, num_key_value_heads=8,
                  head_dim=128, num_hidden_layers=28, rope_theta=1_000_000.0, rms_norm_eps=1e-6)
    F.SELECT_LAYER = 12
    F.TOKENS_PER_IMAGE = (F.VISION["image_size"] // F.VISION["patch_size"]) ** 2  # 256
    F.STATE_DIM, F.ACTION_DIM, F.HORIZON = 64, 32, 16
    F.EMBODIMENTS = 32
    F.DIT = dict(num_attention_heads=32, attention_head_dim=48, num_layers=16, output_dim=1024)
    F.VL_ATTN = dict(num_attention_heads=32, attention_head_dim=64, num_layers=4)
else:
    F.EMBODIMENTS = 32
VOCAB = 151_680
# Qwen3's / Eagle 2.5's ids of the tokens the chat template writes.
SPECIAL_IDS = {"<|endoftext|>": 151643, "<|im_start|>": 151644, "<|im_end|>": 151645,
               "<IMG_CONTEXT>": 151669, "<img>": 151670, "</img>": 151671}
MAX_POSITIONS = 40960
MAX_SEQ_LEN = 1024  # action_head_cfg.max_seq_len of N1.5-3B (the tiny script has 64)
EMBODIMENT_ID = 31  # new_embodiment
TASK = "pick up the red block and put it in the bowl"
ROBOT_STATE = 6

_tiny_groot_config_dict = F.groot_config_dict


def groot_config_dict(eagle_config: dict) -> dict:
    cfg = _tiny_groot_config_dict(eagle_config)
    cfg["action_head_cfg"]["max_seq_len"] = MAX_SEQ_LEN
    return cfg


F.groot_config_dict = groot_config_dict


@contextmanager
def skip_init():
    """nn.Linear / nn.Embedding / LayerNorm construction without drawing their initial values:
    every parameter is overwritten afterwards (randomize_ or load_state_dict)."""
    names = ["normal_", "uniform_", "kaiming_uniform_", "kaiming_normal_", "xavier_uniform_",
             "xavier_normal_", "trunc_normal_", "zeros_", "ones_", "constant_"]
    saved = {n: getattr(torch.nn.init, n) for n in names}
    for n in names:
        setattr(torch.nn.init, n, lambda t, *a, **k: t)
    try:
        yield
    finally:
        for n, f in saved.items():
            setattr(torch.nn.init, n, f)


def write_assets(cache_dir: Path) -> tuple[dict, object]:
    """Eagle's config (full sizes, real special-token ids) where lerobot reads it, and the small
    BPE used for the text pieces."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    F.train_tokenizer(cache_dir)
    config = F.write_eagle_assets(cache_dir, VOCAB, SPECIAL_IDS)
    config["text_config"]["max_position_embeddings"] = MAX_POSITIONS
    (cache_dir / "config.json").write_text(json.dumps(config, indent=2))
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers

    tok = Tokenizer(models.BPE.from_file(str(cache_dir / "vocab.json"), str(cache_dir / "merges.txt")))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    return config, tok


def prompt_ids(tok, cameras: int) -> list[int]:
    """What Eagle 2.5's processor makes of one user turn: default system turn, per camera
    <img> + 256 × <IMG_CONTEXT> + </img>, the task as str([task]), the assistant prompt."""
    s = SPECIAL_IDS
    text = lambda t: tok.encode(t).ids  # noqa: E731
    ids = [s["<|im_start|>"]] + text("system\nYou are a helpful assistant.") + [s["<|im_end|>"]] + text("\n")
    ids += [s["<|im_start|>"]] + text("user\n")
    for _ in range(cameras):
        ids += [s["<img>"]] + [s["<IMG_CONTEXT>"]] * F.TOKENS_PER_IMAGE + [s["</img>"]]
    ids += text(str([TASK])) + [s["<|im_end|>"]] + text("\n") + [s["<|im_start|>"]] + text("assistant\n")
    return ids


def build_model(eagle_config: dict, out: Path):
    with skip_init():
        return F.build_model(eagle_config, out)


def inputs_for(tok, cameras: int, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed + 17)
    size = F.VISION["image_size"]
    yy, xx = torch.meshgrid(torch.linspace(0, 1, size), torch.linspace(0, 1, size), indexing="ij")
    pixels = []
    for i in range(cameras):
        base = torch.stack([(xx + 0.3 * i) % 1.0, yy, (xx * yy + 0.5 * i) % 1.0])
        frame = (0.8 * base + 0.2 * torch.rand((3, size, size), generator=g)).clamp(0, 1)
        u8 = (frame * 255.0).to(torch.uint8)  # the processor's truncation
        pixels.append((u8.float() / 255.0 - 0.5) / 0.5)
    ids = torch.tensor([prompt_ids(tok, cameras)], dtype=torch.int64)
    state = torch.zeros(1, 1, F.STATE_DIM)
    state[0, 0, :ROBOT_STATE] = torch.rand(ROBOT_STATE, generator=g) * 2 - 1  # min-max normalised
    return {
        "eagle_input_ids": ids,
        "eagle_attention_mask": torch.ones_like(ids),
        "eagle_pixel_values": torch.stack(pixels).contiguous(),
        "eagle_image_sizes": torch.tensor([[size, size]] * cameras, dtype=torch.int64),
        "state": state,
        "state_mask": (torch.arange(F.STATE_DIM) < ROBOT_STATE).view(1, 1, -1),
        "embodiment_id": torch.tensor([EMBODIMENT_ID], dtype=torch.int64),
    }


def check_shards(model, out: Path) -> int:
    from safetensors import safe_open

    index = out / "model.safetensors.index.json"
    assert index.is_file(), "expected a sharded checkpoint (lower --shard-size)"
    params = model.state_dict()
    seen = set()
    for shard in sorted(set(json.loads(index.read_text())["weight_map"].values())):
        with safe_open(str(out / shard), framework="pt") as f:
            for name in f.keys():
                assert torch.equal(f.get_tensor(name), params[name]), name
                seen.add(name)
    missing = [k for k in params if k not in seen]
    assert all(k.endswith("lm_head.weight") for k in missing), missing
    return len(seen)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cameras", type=int, default=1)
    ap.add_argument("--capture-steps", type=int, nargs="+", default=[3])
    ap.add_argument("--qk-gain", type=float, default=2.0, help="gain of the DiT's q/k projections")
    ap.add_argument("--other-qk-gain", type=float, default=1.0)
    ap.add_argument("--shard-size", default="2GB")
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(os.cpu_count() or 1)
    t_start = time.time()

    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    cache_dir = F.CACHE / F.ASSETS_REPO
    eagle_config, tok = write_assets(cache_dir)

    model = build_model(eagle_config, out)
    n_params = sum(p.numel() for p in model.parameters())
    print(f"built in {time.time() - t_start:.0f} s: {n_params / 1e9:.3f} B parameters", flush=True)
    stats = F.randomize_(model, args.seed, args.qk_gain, args.other_qk_gain)
    print(f"randomised at {time.time() - t_start:.0f} s", flush=True)
    model.save_pretrained(str(out), safe_serialization=True, max_shard_size=args.shard_size)
    n_saved = check_shards(model, out)
    print(f"saved and checked {n_saved} tensors at {time.time() - t_start:.0f} s", flush=True)

    inputs = inputs_for(tok, args.cameras, args.seed)
    g = torch.Generator().manual_seed(args.seed + 99)
    noise = torch.randn((1, F.HORIZON, F.ACTION_DIM), generator=g, dtype=torch.float32)
    t0 = time.time()
    with torch.no_grad(), F.Recorder(model) as rec, F.fixed_randn(noise) as calls:
        out_batch = model.get_action(dict(inputs))
    reference_s = time.time() - t0
    assert calls == [tuple(noise.shape)], calls
    actions = out_batch["action_pred"].detach().clone()
    n_blocks = len(model.action_head.model.transformer_blocks)
    self_blocks = [i for i in range(n_blocks) if i % 2 == 1]
    cross_blocks = [i for i in range(n_blocks) if i % 2 == 0]
    steps = args.capture_steps
    self_attention = torch.stack([torch.stack([rec.attention[i][s] for i in self_blocks]) for s in steps])
    cross_attention = torch.stack([torch.stack([rec.attention[i][s] for i in cross_blocks]) for s in steps])

    ref = {
        "input_ids": inputs["eagle_input_ids"].contiguous(),
        "attention_mask": inputs["eagle_attention_mask"].contiguous(),
        "pixel_values": inputs["eagle_pixel_values"].contiguous(),
        "state": inputs["state"].contiguous(),
        "embodiment_id": inputs["embodiment_id"].contiguous(),
        "noise": noise,
        "backbone_features": rec.backbone_features.contiguous(),
        "vl_features": rec.vl_features.contiguous(),
        "velocities": torch.stack(rec.velocities).contiguous(),
        "actions": actions.contiguous(),
        "self_attention": self_attention.contiguous(),
        "cross_attention": cross_attention.contiguous(),
        "capture_steps": torch.tensor(steps, dtype=torch.int64),
    }
    from safetensors.torch import save_file

    save_file(ref, str(out / "reference.safetensors"))
    eagle_out = out / "eagle"
    eagle_out.mkdir()
    shutil.copy(cache_dir / "config.json", eagle_out / "config.json")

    import importlib.metadata as md

    meta = {
        "seed": args.seed,
        "qk_gain": args.qk_gain,
        "other_qk_gain": args.other_qk_gain,
        "command": " ".join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:])),
        "versions": {p: md.version(p) for p in ["lerobot", "torch", "transformers", "diffusers"]},
        "parameters": n_params,
        "task": TASK,
        "cameras": args.cameras,
        "tokens": int(inputs["eagle_input_ids"].shape[1]),
        "embodiment_id": EMBODIMENT_ID,
        "capture_steps": steps,
        "randomized": stats,
        "reference_get_action_s": round(reference_s, 2),
        "shapes": {k: list(v.shape) for k, v in ref.items()},
        "self_attention_max_weight_per_block": [float(self_attention[:, b].max()) for b in range(len(self_blocks))],
        "self_attention_blocks": self_blocks,
        "cross_attention_blocks": cross_blocks,
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    shutil.rmtree(F.CACHE, ignore_errors=True)
    print(json.dumps({k: meta[k] for k in ["parameters", "tokens", "shapes", "reference_get_action_s",
                                           "self_attention_max_weight_per_block"]}, indent=1))
    print("actions[0, :2, :4]:", actions[0, :2, :4])
    print(f"done in {time.time() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
