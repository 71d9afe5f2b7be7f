"""Reference fixtures for vla-preprocess, produced by the real reference code.

Images: openpi_client.image_tools.resize_with_pad (PIL bilinear, zero pad).
Prompts: the lerobot 0.6.1 pi0.5 prompt format (copied verbatim below from
lerobot/policies/pi05/processor_pi05.py) tokenized by the Python `tokenizers`
library on the committed tokenizer.json, with truncation + right padding set up
the way transformers' fast tokenizer sets them for
`tok(text, max_length=L, truncation=True, padding="max_length", padding_side="right")`.
(tools/preprocess/make_lerobot_fixtures.py cross-checks prompts with the real
lerobot step + transformers when the lerobot venv exists.)

Run: /work/venv/openpi/bin/python tools/preprocess/make_fixtures.py
(venv: openpi-client, numpy<2, tokenizers==0.22.x). Deterministic.
"""
import json
from pathlib import Path

import numpy as np
from openpi_client import image_tools
from PIL import Image
from tokenizers import Tokenizer

FIX = Path(__file__).resolve().parents[2] / "crates/preprocess/tests/fixtures"


def make_image(h, w, seed, channels=3):
    # Smooth gradients + noise + a hard edge: exercises both interpolation
    # and rounding, while keeping the PNGs small.
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack(
        [
            255 * xx / max(w - 1, 1),
            255 * yy / max(h - 1, 1),
            127 + 120 * np.sin((xx + 2 * yy) / 3.0),
        ],
        axis=-1,
    )[..., :channels]
    base[(xx > w // 3) & (yy < h // 2)] = 255 - base[(xx > w // 3) & (yy < h // 2)]
    img = base + rng.integers(-40, 41, size=base.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


IMAGE_CASES = [
    # name, h, w, targets, channels (1 = grayscale PNG, converted to RGB on load)
    ("img_37x53", 37, 53, [32, 48]),
    ("img_100x31", 31, 100, [32, 48]),
    ("img_5x200", 200, 5, [48, 64]),  # 5 wide: at 32 PIL would get width 0 and raise
    ("img_224x224", 224, 224, [32, 48]),
    ("img_32x32", 32, 32, [32]),  # already the right size: returned untouched
    ("img_10x7", 7, 10, [32, 48]),  # upscaling
    ("img_300x97", 97, 300, [48]),
    ("img_gray_41x29", 29, 41, [32], 1),
]


def images():
    cases = []
    for seed, (name, h, w, targets, *ch) in enumerate(IMAGE_CASES):
        channels = ch[0] if ch else 3
        arr = make_image(h, w, seed, channels)
        mode = "L" if channels == 1 else "RGB"
        png = f"{name}.png"
        Image.fromarray(arr.squeeze() if channels == 1 else arr, mode=mode).save(FIX / png, optimize=True)
        # Reload exactly as a robot client would: PIL decode, convert to RGB.
        rgb = np.asarray(Image.open(FIX / png).convert("RGB"))
        for t in targets:
            out = image_tools.resize_with_pad(rgb, t, t)
            assert out.shape == (t, t, 3) and out.dtype == np.uint8
            raw = f"{name}_to{t}.rgb"
            (FIX / raw).write_bytes(out.tobytes())
            cases.append({"input": png, "height": h, "width": w, "target": t, "expected_hwc_u8": raw})
    return cases


def pi05_prompt(task, state):
    # Verbatim from lerobot 0.6.1 Pi05PrepareStateTokenizerProcessorStep.__call__
    discretized_states = np.digitize(np.asarray(state, dtype=np.float32), bins=np.linspace(-1, 1, 256 + 1)[:-1]) - 1
    cleaned_text = task.strip().replace("_", " ").replace("\n", " ")
    state_str = " ".join(map(str, discretized_states))
    return f"Task: {cleaned_text}, State: {state_str};\nAction: "


PROMPT_CASES = [
    ("pick up the red block", [0.0, -1.0, 1.0, 0.5, -0.5, 0.99, -0.999, 0.0078125], 64),
    ("  put_the_cup\nin the   drawer \t", [-1.5, 2.0, 0.00390625, -0.00390625], 64),
    ("\n  open   the\tdoor \n\n", [0.1, 0.2, 0.3], 48),
    ("Stack_the blue cube on the green cube and then push the drawer closed slowly", [0.25] * 14, 40),
    ("fold the towel", [-0.9921875, -0.9921875000001, 0.9921875, 0.9999999], 32),
    ("move", [], 16),
    ("wipe the table", [0.123456, -0.654321, 0.5, -0.75, 0.875, 0.0, -0.0, 0.33], 24),  # truncated
    ("é ünicode_ok — grasp", [0.0], 40),
]


def prompts():
    tok = Tokenizer.from_file(str(FIX / "tokenizer.json"))
    cases = []
    for task, state, max_len in PROMPT_CASES:
        tok.enable_truncation(max_length=max_len, strategy="longest_first", direction="right")
        tok.enable_padding(direction="right", pad_id=tok.token_to_id("<pad>"), pad_token="<pad>", length=max_len)
        enc = tok.encode(pi05_prompt(task, state))
        cases.append(
            {
                "task": task,
                "state": [float(np.float32(s)) for s in state],
                "max_len": max_len,
                "full_prompt": pi05_prompt(task, state),
                "tokens": enc.ids,
                "mask": [bool(m) for m in enc.attention_mask],
                "truncated": len(enc.overflowing) > 0,
            }
        )
    return cases


def main():
    FIX.mkdir(parents=True, exist_ok=True)
    (FIX / "images.json").write_text(json.dumps(images(), indent=1) + "\n")
    (FIX / "prompts.json").write_text(json.dumps(prompts(), indent=1, ensure_ascii=False) + "\n")
    print("wrote", FIX)


if __name__ == "__main__":
    main()
