"""The quick start's observation: one Meta-World push-v3 frame at a held-out position, as the
harness sends it (rendered at 64², resized with openpi-client's resize_with_pad to the
checkpoint's 56²), with the policy state and prompt beside it.

  python tools/eval/make_example_frame.py --model weights/mw-push-v3-s4
writes MODEL/example.png and MODEL/example.json ({"prompt", "state", "seed"}).
"""
import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402
from openpi_client import image_tools  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mwenv  # noqa: E402
from harness import EVAL_SEED_BASE  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--task", default="push-v3")
    ap.add_argument("--episode", type=int, default=0, help="held-out episode (seed EVAL_SEED_BASE + episode)")
    args = ap.parse_args()
    size = json.loads((args.model / "config.json").read_text())["image_resolution"]
    seed = EVAL_SEED_BASE + args.episode
    env = mwenv.Env(args.task, seed=EVAL_SEED_BASE, size=64)
    env.env.seed(seed)
    obs = env.reset()
    frame = image_tools.resize_with_pad(env.render(), size[0], size[1])
    Image.fromarray(frame).save(args.model / "example.png")
    state = [round(float(x), 6) for x in mwenv.policy_state(obs)]
    (args.model / "example.json").write_text(json.dumps({"prompt": env.prompt, "state": state, "seed": seed}, indent=1) + "\n")
    print(env.prompt, ",".join(str(x) for x in state))
    env.close()


if __name__ == "__main__":
    main()
