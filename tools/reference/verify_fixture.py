#!/usr/bin/env python
"""Re-check a fixture: load its checkpoint with load_reference_model, rerun lerobot's
sample_actions on the stored inputs and compare with the stored actions (and attention).

    python tools/reference/verify_fixture.py tests/fixtures/tiny_f32_1cam [--low-mem]
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

from make_parity_fixture import ExpertAttentionCapture, run_sample  # noqa: E402
from pi05_ref import load_reference_model  # noqa: E402


def load_inputs(ref: dict):
    n = sum(1 for k in ref if k.startswith("image_mask"))
    images = [ref[f"image{i}"] for i in range(n)]
    img_masks = [ref[f"image_mask{i}"].bool() for i in range(n)]
    return images, img_masks, ref["tokens"], ref["token_mask"].bool(), ref["noise"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("fixture_dir")
    ap.add_argument("--low-mem", action="store_true")
    args = ap.parse_args()
    d = Path(args.fixture_dir)
    ref = load_file(str(d / "reference.safetensors"))
    model = load_reference_model(d / "checkpoint", dtype="float32", low_mem=args.low_mem or None)
    images, img_masks, tokens, token_mask, noise = load_inputs(ref)
    steps = model.config.num_inference_steps
    cap = ExpertAttentionCapture(model, None if "attention" in ref else set())
    with cap:
        actions = run_sample(model, images, img_masks, tokens, token_mask, noise, steps)
    diff = float((actions - ref["actions"]).abs().max())
    print(f"{d}: actions max|diff| = {diff:.3g} (exact: {torch.equal(actions, ref['actions'])})")
    ok = torch.equal(actions, ref["actions"])
    if "attention" in ref:
        att, _ = cap.stacked()
        if att.shape == ref["attention"].shape:
            adiff = float((att - ref["attention"]).abs().max())
            print(f"  attention max|diff| = {adiff:.3g}")
            ok = ok and adiff == 0.0
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
