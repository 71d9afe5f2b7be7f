"""Normalisation stats and the example frame of the demo checkpoint (see make_demo.sh).

Stats: lerobot's own NormalizerProcessorStep / UnnormalizerProcessorStep pipelines, saved by
lerobot's save_pretrained through tools/preprocess/make_lerobot_fixtures.py (its
`lerobot_ckpt`, with the demo's dims and plausible per-joint ranges), so the files are what
a lerobot pi05 checkpoint ships: policy_preprocessor.json + normalizer safetensors,
policy_postprocessor.json + unnormalizer safetensors, QUANTILES mode.

Frame: a 320×240 synthetic table-top scene drawn with PIL (a red block, a blue bowl, a green
cube); no photograph.
"""
import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools/preprocess"))

STATE_DIM, ACTION_DIM = 8, 7


def demo_stats():
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    # state: 7 joint angles (rad) + gripper opening (m); action: 6 end-effector deltas + gripper.
    sq01 = f32([-2.0, -1.2, -2.0, -2.6, -2.0, 0.2, -2.0, 0.0])
    sq99 = f32([2.0, 1.2, 2.0, -0.2, 2.0, 3.0, 2.0, 0.08])
    aq01 = f32([-0.9, -0.9, -0.9, -0.25, -0.25, -0.25, -1.0])
    aq99 = f32([0.9, 0.9, 0.9, 0.25, 0.25, 0.25, 1.0])

    def block(q01, q99):
        mid, half = (q01 + q99) / 2, (q99 - q01) / 2
        return {"q01": q01, "q99": q99, "mean": mid, "std": half / 2, "min": q01 - 0.1 * half, "max": q99 + 0.1 * half}

    return {"observation.state": block(sq01, sq99), "action": block(aq01, aq99)}


def write_stats(out: Path, work: Path):
    import make_lerobot_fixtures as m
    from lerobot.configs import NormalizationMode

    m.FIX = work
    m.STATE_DIM, m.ACTION_DIM, m.MODEL_DIM = STATE_DIM, ACTION_DIM, 32
    m.stats = demo_stats
    case = m.lerobot_ckpt("demo_stats", NormalizationMode.QUANTILES)
    for f in sorted((work / "demo_stats").iterdir()):
        shutil.copy(f, out / f.name)
        print("wrote", out / f.name)
    print("lerobot normalises state", case["states"][0][:3], "->", case["expected_states"][0][:3])


def write_frame(path: Path):
    from PIL import Image, ImageDraw, ImageFilter

    w, h = 320, 240
    y = np.linspace(0, 1, h)[:, None, None]
    wall = np.array([205, 210, 218]) * (1 - 0.25 * y) + np.array([160, 168, 180]) * 0.25 * y
    img = np.broadcast_to(wall, (h, w, 3)).copy()
    top = 110  # table edge
    t = np.linspace(0, 1, h - top)[:, None, None]
    wood = np.array([150, 105, 65]) * (0.8 + 0.35 * t)
    grain = (np.sin(np.arange(w) / 7.0) * 6 + np.sin(np.arange(w) / 2.3) * 3)[None, :, None]
    img[top:] = np.clip(wood + grain, 0, 255)
    im = Image.fromarray(img.astype(np.uint8))
    d = ImageDraw.Draw(im, "RGBA")
    # shadows, then objects
    d.ellipse([58, 186, 132, 200], fill=(40, 25, 15, 90))
    d.ellipse([176, 176, 272, 196], fill=(40, 25, 15, 90))
    d.ellipse([226, 148, 282, 158], fill=(40, 25, 15, 80))
    # red block (front face + top face)
    d.polygon([(66, 150), (114, 150), (114, 192), (66, 192)], fill=(200, 30, 35))
    d.polygon([(66, 150), (80, 138), (128, 138), (114, 150)], fill=(235, 70, 70))
    d.polygon([(114, 150), (128, 138), (128, 180), (114, 192)], fill=(150, 20, 25))
    # blue bowl
    d.chord([180, 140, 270, 192], 0, 180, fill=(40, 80, 190))
    d.ellipse([180, 156, 270, 176], fill=(25, 50, 130))
    d.ellipse([186, 159, 264, 173], fill=(60, 105, 210))
    # small green cube, further back
    d.polygon([(232, 124), (254, 124), (254, 152), (232, 152)], fill=(40, 150, 60))
    d.polygon([(232, 124), (240, 118), (262, 118), (254, 124)], fill=(80, 190, 95))
    d.polygon([(254, 124), (262, 118), (262, 146), (254, 152)], fill=(25, 110, 45))
    # gripper fingers entering from the top
    d.rectangle([140, 0, 176, 40], fill=(70, 72, 78))
    d.rectangle([136, 40, 146, 78], fill=(95, 98, 105))
    d.rectangle([170, 40, 180, 78], fill=(95, 98, 105))
    im = im.filter(ImageFilter.GaussianBlur(0.6))
    im.save(path, optimize=True)
    print("wrote", path, im.size)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--work", required=True, type=Path)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    write_stats(args.out, args.work)
    write_frame(args.out / "example.png")


if __name__ == "__main__":
    main()
