"""lerobot 0.6.1's in-model resize of a frame, for the Rust port (preprocess/src/image/torch.rs).

For each fixture PNG and target size: the frame as lerobot's robot path hands it to the
policy (`prepare_observation_for_inference`: uint8 HWC -> float32 / 255 -> contiguous CHW),
then exactly what `PI05Pytorch._preprocess_images` does: permute to [B, H, W, C],
`resize_with_pad_torch`, `* 2.0 - 1.0`. Written as raw little-endian float32 C×H×W: img_<name>_torch<S>.f32.

Run: /work/venv/ref/bin/python tools/preprocess/make_torch_resize_fixtures.py
"""
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from lerobot.policies.common.vla_utils import resize_with_pad_torch

FIX = Path(__file__).resolve().parents[2] / "crates/preprocess/tests/fixtures"
CASES = [("img_100x31", 48), ("img_37x53", 32), ("img_5x200", 48), ("img_300x97", 48),
         ("img_10x7", 32), ("img_gray_41x29", 32), ("img_224x224", 48), ("img_32x32", 32)]

for name, size in CASES:
    rgb = np.asarray(Image.open(FIX / f"{name}.png").convert("RGB"))
    chw = (torch.from_numpy(rgb.copy()).to(torch.float32) / 255).permute(2, 0, 1).contiguous()
    img = chw[None].permute(0, 2, 3, 1)  # [1, H, W, C], a view of the CHW frame
    if img.shape[1:3] != (size, size):
        img = resize_with_pad_torch(img, size, size)
    img = img * 2.0 - 1.0
    out = img[0].permute(2, 0, 1).contiguous().numpy().astype("<f4")
    (FIX / f"{name}_torch{size}.f32").write_bytes(out.tobytes())
    print(name, size, out.shape, float(out.min()), float(out.max()))
