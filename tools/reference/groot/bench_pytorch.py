#!/usr/bin/env python
"""Time lerobot 0.5.1's GR00TN15.get_action on a checkpoint and its reference inputs, on CPU.

    flock /work/bigmem.lock $GROOT_PY tools/reference/groot/bench_pytorch.py weights/groot_full_random \
        --precision f32 --runs 3

The checkpoint is one written by make_full_size.py (Isaac-GR00T layout, with `eagle/config.json`
beside it and `reference.safetensors`). The model is built the way the fixture scripts build it
(GR00TN15(config, path), then load_state_dict from the shards: from_pretrained crashes under
transformers 5 and re-initialises mlp1), then, for `--precision bf16`, as lerobot's `use_bf16`
(GrootPolicy, the default) runs it: float32 parameters, `compute_dtype` "bfloat16" (prepare_input
casts the float inputs to bfloat16) and get_action under torch.autocast(bfloat16).

Times one warm-up and RUNS runs of get_action (torch threads = cores unless --threads), with the
noise fixed to the reference's. Each run is split by forward hooks into encode (the backbone
through the action head's VL self-attention, what the Rust engine's `encode` does) and the rest
(state encoder + 4 denoising steps). Prints the medians, max |Δ| of the actions against the
reference, and the peak RSS: over loading (VmHWM), and over the runs alone (VmHWM reset through
/proc/self/clear_refs after loading). Run one precision per process.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_full_size as M  # noqa: E402  (full sizes, skip_init; sets the offline cache first)
import make_groot_fixture as F  # noqa: E402

import torch  # noqa: E402


def vm_hwm_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def reset_peak() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError as e:  # not Linux, or not allowed
        print("cannot reset the peak RSS:", e)


def load(dir: Path, precision: str):
    from lerobot.policies.groot.groot_n1 import GR00TN15, GR00TN15Config
    from safetensors import safe_open

    cache_dir = F.CACHE / F.ASSETS_REPO
    cache_dir.mkdir(parents=True, exist_ok=True)
    eagle_config = json.loads((dir / "eagle" / "config.json").read_text())
    (cache_dir / "config.json").write_text(json.dumps(eagle_config))
    cfg = json.loads((dir / "config.json").read_text())
    for k in ("architectures", "model_type", "transformers_version", "dtype", "torch_dtype"):
        cfg.pop(k, None)
    if precision == "bf16":
        cfg["compute_dtype"] = "bfloat16"
    F.siglip_without_flash_attention()
    with M.skip_init():
        model = GR00TN15(GR00TN15Config(**cfg), local_model_path=str(dir))
    model.eval()
    params = model.state_dict()
    index = json.loads((dir / "model.safetensors.index.json").read_text())
    loaded = set()
    with torch.no_grad():
        for shard in sorted(set(index["weight_map"].values())):
            with safe_open(str(dir / shard), framework="pt") as f:
                for name in f.keys():
                    params[name].copy_(f.get_tensor(name))
                    loaded.add(name)
    missing = [k for k in params if k not in loaded]
    assert all(k.endswith("lm_head.weight") for k in missing), missing
    return model


def reference_inputs(dir: Path):
    from safetensors.torch import load_file

    r = load_file(str(dir / "reference.safetensors"))
    cameras, _, h, w = r["pixel_values"].shape
    state_dim = r["state"].shape[-1]
    inputs = {
        "eagle_input_ids": r["input_ids"],
        "eagle_attention_mask": r["attention_mask"],
        "eagle_pixel_values": r["pixel_values"],
        "eagle_image_sizes": torch.tensor([[h, w]] * cameras, dtype=torch.int64),
        "state": r["state"],
        "state_mask": (r["state"] != 0).view(1, 1, state_dim),
        "embodiment_id": r["embodiment_id"],
    }
    return inputs, r["noise"], r["actions"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir")
    ap.add_argument("--precision", choices=["f32", "bf16"], default="f32")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    dir = Path(args.dir)

    t0 = time.time()
    model = load(dir, args.precision)
    load_s = time.time() - t0
    load_peak = vm_hwm_mib()
    inputs, noise, want = reference_inputs(dir)
    print(f"loaded {dir} ({args.precision}) in {load_s:.1f} s, peak RSS {load_peak:.0f} MiB; "
          f"{inputs['eagle_input_ids'].shape[1]} tokens, torch {torch.__version__}, {args.threads} threads",
          flush=True)

    marks = {}
    head = model.action_head
    h1 = model.backbone.register_forward_pre_hook(lambda *a: marks.__setitem__("start", time.perf_counter()))
    h2 = head.vl_self_attention.register_forward_hook(lambda *a: marks.__setitem__("encoded", time.perf_counter()))
    reset_peak()
    encode, rest, total = [], [], []
    actions = None
    for run in range(args.runs + 1):
        with torch.no_grad(), F.fixed_randn(noise), torch.autocast(
            device_type="cpu", dtype=torch.bfloat16, enabled=args.precision == "bf16"
        ):
            t = time.perf_counter()
            out = model.get_action(dict(inputs))
            end = time.perf_counter()
        actions = out["action_pred"].float()
        e, d = marks["encoded"] - marks["start"], end - marks["encoded"]
        print(f"  {'warm-up' if run == 0 else 'run    '} get_action {end - t:.3f} s (encode {e:.3f} s, denoise {d:.3f} s)",
              flush=True)
        if run > 0:
            encode.append(e)
            rest.append(d)
            total.append(end - t)
    h1.remove()
    h2.remove()
    diff = (actions - want).abs().max().item()
    runs_peak = vm_hwm_mib()
    maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"bench (PyTorch {args.precision}, {args.runs} runs, median): get_action {statistics.median(total):.3f} s "
          f"= encode {statistics.median(encode):.3f} s + denoise {statistics.median(rest):.3f} s")
    print(f"actions max |Δ| vs the f32 reference {diff:.3e}")
    print(f"peak RSS: loading {load_peak:.0f} MiB, runs {runs_peak:.0f} MiB (ru_maxrss {maxrss:.0f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
