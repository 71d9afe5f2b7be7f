#!/usr/bin/env python
"""lerobot 0.5.1's GR00T action head in float64 on a reference's own backbone features: what the
reference's float32 rounding is, measured (the project's rule for ill-conditioned fixtures is that
we are judged against float64 and must be no worse than the reference itself).

    flock /work/bigmem.lock nice -n 5 $GROOT_PY tools/reference/groot/action_head_f64.py \
        --dir weights/groot_full_random          # writes DIR/reference_head_f64.safetensors

The head is lerobot's FlowmatchingActionHead built from DIR/config.json's action_head_cfg and
loaded with the checkpoint's `action_head.*` tensors; it is run twice, in float32 and in float64,
through its own get_action on the reference's `backbone_features` (so vlln and the VL
self-attention run here too), state, embodiment id and noise (torch.randn patched as in
make_groot_fixture.py), the DiT attention recorded by make_groot_fixture.Recorder at the
reference's `capture_steps`. In the float64 run the two sinusoidal timestep embeddings (diffusers'
get_timestep_embedding and lerobot's SinusoidalPositionalEncoding), which compute in float32
whatever the model's dtype, are computed in float64 too; nothing else is changed.

Writes (F64): vl_features, velocities (all steps), actions, self_attention, cross_attention (at
capture_steps, the reference's layout), capture_steps (I64); its metadata `max_abs_diff` has the
max |Δ| below, per step too for the velocities and the attention. Prints max |Δ| of the reference,
and of this script's own float32 run (a check that the head alone reproduces the full model's
reference), against float64. About 13 GB of RAM at peak (the f32 and the f64 copy of ~1 B
parameters): run it under the big-memory lock.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_groot_fixture as F  # noqa: E402

import torch  # noqa: E402
from safetensors import safe_open  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402


class HeadOnly(torch.nn.Module):
    """What F.Recorder hooks: `.action_head`, and a `.backbone` that never runs."""

    def __init__(self, head):
        super().__init__()
        self.action_head = head
        self.backbone = torch.nn.Identity()


def build_head(dir_: Path):
    from lerobot.policies.groot.action_head.flow_matching_action_head import (
        FlowmatchingActionHead, FlowmatchingActionHeadConfig)

    cfg = json.loads((dir_ / "config.json").read_text())["action_head_cfg"]
    from make_full_size import skip_init

    with skip_init():
        head = FlowmatchingActionHead(FlowmatchingActionHeadConfig(**cfg))
    index = json.loads((dir_ / "model.safetensors.index.json").read_text())["weight_map"]
    state = {}
    for shard in sorted({v for k, v in index.items() if k.startswith("action_head.")}):
        with safe_open(str(dir_ / shard), framework="pt") as f:
            for name in f.keys():
                if name.startswith("action_head."):
                    state[name[len("action_head."):]] = f.get_tensor(name)
    head.load_state_dict(state, strict=True)
    del state
    head.eval()
    return head, cfg


@contextmanager
def f64_sinusoids():
    """The two timestep embeddings in float64 (they are float32 in lerobot/diffusers whatever the
    model's dtype). Same formulas, same operations order."""
    from diffusers.models import embeddings as E
    from lerobot.policies.groot.action_head import action_encoder as A

    def get_timestep_embedding(timesteps, embedding_dim, flip_sin_to_cos=False, downscale_freq_shift=1,
                               scale=1, max_period=10000):
        half_dim = embedding_dim // 2
        exponent = -math.log(max_period) * torch.arange(0, half_dim, dtype=torch.float64)
        exponent = exponent / (half_dim - downscale_freq_shift)
        emb = timesteps[:, None].double() * torch.exp(exponent)[None, :]
        emb = scale * emb
        emb = torch.cat([torch.sin(emb), torch.cos(emb)], dim=-1)
        if flip_sin_to_cos:
            emb = torch.cat([emb[:, half_dim:], emb[:, :half_dim]], dim=-1)
        if embedding_dim % 2 == 1:
            emb = torch.nn.functional.pad(emb, (0, 1, 0, 0))
        return emb

    def sinusoidal_forward(self, timesteps):
        timesteps = timesteps.double()
        half_dim = self.embedding_dim // 2
        exponent = -torch.arange(half_dim, dtype=torch.float64) * (
            torch.log(torch.tensor(10000.0, dtype=torch.float64)) / half_dim)
        freqs = timesteps.unsqueeze(-1) * exponent.exp()
        return torch.cat([torch.sin(freqs), torch.cos(freqs)], dim=-1)

    saved = (E.get_timestep_embedding, A.SinusoidalPositionalEncoding.forward)
    E.get_timestep_embedding = get_timestep_embedding
    A.SinusoidalPositionalEncoding.forward = sinusoidal_forward
    try:
        yield
    finally:
        E.get_timestep_embedding, A.SinusoidalPositionalEncoding.forward = saved


def run(head, ref: dict, dtype, steps: list[int]) -> dict:
    from transformers.feature_extraction_utils import BatchFeature

    head = head.to(dtype)
    backbone = BatchFeature(data={
        "backbone_features": ref["backbone_features"].to(dtype),
        "backbone_attention_mask": torch.ones(ref["backbone_features"].shape[:2], dtype=torch.int64),
    })
    action_input = BatchFeature(data={
        "state": ref["state"].to(dtype),
        "embodiment_id": ref["embodiment_id"],
    })
    noise = ref["noise"]  # f32 values, exact in f64; fixed_randn casts to get_action's dtype
    model = HeadOnly(head)
    t0 = time.time()
    with torch.no_grad(), F.Recorder(model) as rec, F.fixed_randn(noise) as calls:
        out = head.get_action(backbone, action_input)
    assert calls == [tuple(noise.shape)], calls
    n_blocks = len(head.model.transformer_blocks)
    self_blocks = [i for i in range(n_blocks) if i % 2 == 1]
    cross_blocks = [i for i in range(n_blocks) if i % 2 == 0]
    res = {
        "vl_features": rec.vl_features,
        "velocities": torch.stack(rec.velocities),
        "actions": out["action_pred"].detach().clone(),
        "self_attention": torch.stack([torch.stack([rec.attention[i][s] for i in self_blocks]) for s in steps]),
        "cross_attention": torch.stack([torch.stack([rec.attention[i][s] for i in cross_blocks]) for s in steps]),
    }
    for k, v in res.items():
        assert v.dtype == dtype, (k, v.dtype)
    print(f"{dtype}: get_action in {time.time() - t0:.1f} s", flush=True)
    return {k: v.contiguous() for k, v in res.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", required=True, help="checkpoint directory with reference.safetensors")
    ap.add_argument("--reference", help="default DIR/reference.safetensors")
    ap.add_argument("--out", help="default DIR/reference_head_f64.safetensors")
    args = ap.parse_args(argv)
    torch.set_num_threads(os.cpu_count() or 1)
    dir_ = Path(args.dir)
    ref = load_file(args.reference or str(dir_ / "reference.safetensors"))
    steps = [int(s) for s in ref["capture_steps"]] if "capture_steps" in ref else list(range(4))

    head, cfg = build_head(dir_)
    F.HORIZON = cfg["action_horizon"]  # the Recorder keeps the last HORIZON rows of each velocity
    n = sum(p.numel() for p in head.parameters())
    print(f"action head: {n / 1e9:.3f} B parameters; capture steps {steps}", flush=True)

    r32 = run(head, ref, torch.float32, steps)
    with f64_sinusoids():
        r64 = run(head, ref, torch.float64, steps)
    del head

    keys = ["vl_features", "velocities", "actions", "self_attention", "cross_attention"]
    rows = {}
    print(f"{'':<16} {'|lerobot f32 ref - f64|':>24} {'|this f32 - f64|':>18} {'|this f32 - ref|':>18} {'max |f64|':>10}")
    for k in keys:
        truth = r64[k]
        d_ref = float((ref[k].double() - truth).abs().max())
        d_own = float((r32[k].double() - truth).abs().max())
        d_same = float((r32[k] - ref[k]).abs().max())
        rows[k] = {"reference_f32_vs_f64": d_ref, "script_f32_vs_f64": d_own, "script_f32_vs_reference": d_same}
        if k in ("velocities", "self_attention", "cross_attention"):
            # Axis 0 is the step (velocities: every step; attention: capture_steps).
            rows[k]["reference_f32_vs_f64_per_step"] = [
                float((ref[k][i].double() - truth[i]).abs().max()) for i in range(truth.shape[0])]
        print(f"{k:<16} {d_ref:>24.3e} {d_own:>18.3e} {d_same:>18.3e} {float(truth.abs().max()):>10.3e}")

    out = {k: r64[k] for k in keys}
    out["capture_steps"] = torch.tensor(steps, dtype=torch.int64)
    path = args.out or str(dir_ / "reference_head_f64.safetensors")
    save_file(out, path, metadata={
        "what": "lerobot 0.5.1 FlowmatchingActionHead.get_action in float64 on reference.safetensors' "
                "backbone_features/state/embodiment_id/noise (tools/reference/groot/action_head_f64.py)",
        "max_abs_diff": json.dumps(rows),
    })
    import shutil

    shutil.rmtree(F.CACHE, ignore_errors=True)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
