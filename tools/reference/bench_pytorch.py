#!/usr/bin/env python
"""Time lerobot's PI05Pytorch.sample_actions on a checkpoint dir + its reference inputs.

    python tools/reference/bench_pytorch.py FIXTURE_DIR [--dtype float32|bfloat16] [--runs 5]
        [--warmup 1] [--threads N] [--steps N]

FIXTURE_DIR holds checkpoint/ and reference.safetensors as written by make_parity_fixture.py
(--checkpoint / --reference override the two paths). --dtype is lerobot's precision setting
(PI05Config.dtype: "bfloat16" casts the Gemma stacks to bf16, keeping vision tower, projector and
norms in f32). Prints one JSON line: {"median_s", "runs", "dtype", "torch_threads", ...}.
For bfloat16 it also reports max |actions - reference actions| (the reference is f32).
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

from pi05_ref import load_reference_model  # noqa: E402

# The environment variables that cap PyTorch's instruction sets on x86.
CPU_CAPS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("fixture_dir", nargs="?")
    ap.add_argument("--checkpoint")
    ap.add_argument("--reference")
    ap.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0 = default)")
    ap.add_argument("--steps", type=int, default=0, help="denoising steps (0 = config num_inference_steps)")
    ap.add_argument("--device", default="cpu", help="cpu or cuda")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    fd = Path(args.fixture_dir) if args.fixture_dir else None
    ckpt = Path(args.checkpoint) if args.checkpoint else fd / "checkpoint"
    refp = Path(args.reference) if args.reference else fd / "reference.safetensors"

    t = time.time()
    model = load_reference_model(ckpt, dtype=args.dtype)
    model.to(args.device)
    load_s = time.time() - t
    ref = load_file(str(refp))
    n = sum(1 for k in ref if k.startswith("image_mask"))
    dev = args.device
    images = [ref[f"image{i}"].to(dev) for i in range(n)]
    img_masks = [ref[f"image_mask{i}"].bool().to(dev) for i in range(n)]
    tokens, token_mask, noise = ref["tokens"].to(dev), ref["token_mask"].bool().to(dev), ref["noise"].to(dev)
    steps = args.steps or model.config.num_inference_steps

    def once():
        with torch.no_grad():
            out = model.sample_actions(images, img_masks, tokens, token_mask, noise=noise.clone(), num_steps=steps)
        if dev.startswith("cuda"):
            torch.cuda.synchronize()
        return out

    for _ in range(args.warmup):
        once()
    times = []
    out = None
    for _ in range(args.runs):
        t = time.perf_counter()
        out = once()
        times.append(time.perf_counter() - t)
    res = {
        "median_s": statistics.median(times),
        "runs": args.runs,
        "dtype": args.dtype,
        "torch_threads": torch.get_num_threads(),
        # Which vectorised kernels ATen picked, and the caps it ran under (compare_pytorch.sh
        # sets them from VLA_CPU).
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_caps": {k: os.environ[k] for k in CPU_CAPS if k in os.environ},
        "min_s": min(times),
        "times_s": [round(x, 4) for x in times],
        "steps": steps,
        "device": dev,
        "load_s": round(load_s, 2),
        "checkpoint": str(ckpt),
    }
    if steps == model.config.num_inference_steps and "actions" in ref:
        res["max_abs_diff_vs_reference"] = float((out.float().cpu() - ref["actions"]).abs().max())
    print(json.dumps(res))


if __name__ == "__main__":
    main()
