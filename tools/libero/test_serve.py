"""What `vla serve` makes of openpi's LIBERO observation (pytest; needs a `vla` binary).

test_observation.py proves that env.observation() is, key for key and pixel for pixel, what
openpi's LIBERO example sends. This test sends that observation to `vla serve` (started as the
harness starts it, with openpi's LIBERO camera map) through the unchanged openpi-client and
checks that the reply is the chunk `vla infer` computes from the same two frames put explicitly
into the cameras openpi's LiberoInputs fills (base_0_rgb = agent view, left_wrist_0_rgb =
wrist; lossless PNG), the same state and prompt, and the same noise seed. So the frames reach
the model byte for byte and in the right slots, the state and the prompt as sent.

  VLA=target/release/vla MUJOCO_GL=egl /work/venv/libero/bin/python -m pytest tools/libero/test_serve.py -q
  (MODEL=DIR picks another LIBERO checkpoint; default weights/libero-spatial-p50)
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

import env as lenv  # noqa: E402
import harness  # noqa: E402

VLA = os.environ.get("VLA", str(ROOT / "target/release/vla"))
MODEL = os.environ.get("MODEL", str(ROOT / "weights/libero-spatial-p50"))


def vla_infer(base_png, wrist_png, prompt, state, seed):
    state_arg = ",".join(repr(float(np.float32(x))) for x in state)
    out = subprocess.run(
        [VLA, "infer", "--model", MODEL, "--image", f"base_0_rgb={base_png}", "--image", f"left_wrist_0_rgb={wrist_png}",
         "--prompt", prompt, "--state", state_arg, "--seed", str(seed), "--json"],
        capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return np.asarray(json.loads(out.stdout)["actions"], dtype=np.float64)


def test_served_libero_observation_equals_vla_infer_on_the_same_frames(tmp_path):
    from openpi_client import websocket_client_policy
    from PIL import Image

    assert Path(VLA).is_file(), f"no vla binary at {VLA}: cargo build --release -p vla-cli, or set VLA"
    assert (Path(MODEL) / "config.json").is_file(), f"no LIBERO checkpoint at {MODEL} (set MODEL)"

    env = lenv.LiberoEnv("libero_spatial", 0)
    try:
        env.reset(0)
        obs, *_ = env.settle(render_last=True)
        request = env.observation(obs)
    finally:
        env.close()
    assert sorted(request) == sorted(lenv.OBS_KEYS)
    server = harness.Server(VLA, MODEL, "static:5", 3, tmp_path / "serve.log", harness.CAMERA_MAP)
    try:
        policy = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=server.port)
        reply = policy.infer(request)
    finally:
        server.stop()
    served = np.asarray(reply["actions"], dtype=np.float64)
    assert int(reply["noise_seed"]) == 3 and int(reply["execution_horizon"]) == 5
    base, wrist = tmp_path / "base.png", tmp_path / "wrist.png"
    Image.fromarray(request["observation/image"]).save(base)
    Image.fromarray(request["observation/wrist_image"]).save(wrist)
    assert np.array_equal(np.asarray(Image.open(base)), request["observation/image"])  # lossless
    want = vla_infer(base, wrist, request["prompt"], request["observation/state"], seed=3)
    assert served.shape == want.shape and np.isfinite(served).all() and np.isfinite(want).all()
    assert np.max(np.abs(served - want)) <= 1e-6
    # the slots matter: the same frames in swapped cameras give another chunk
    swapped = vla_infer(wrist, base, request["prompt"], request["observation/state"], seed=3)
    assert np.isfinite(swapped).all() and np.max(np.abs(served - swapped)) > 1e-4
