"""Demonstrations for libero_spatial from the scripted expert (expert.py), on initial states held
apart from the evaluation ones, recorded as a policy served by `vla serve` will see them.

Per (task, initial state) one file OUT/task{T}_state{S}.npz (resumable: existing files are
skipped; a failed demonstration leaves a `.failed` marker so it is not retried):
* `state` (T, 8) float32 and `action` (T, 7) float32 at every step: the 8-number state of
  openpi's LIBERO client (env.observation) and the expert's clean action. With `--noise` the
  executed action is the expert's plus N(0, σ) on the 3 position dims on every other
  demonstration (DART: the states drift off the expert's path, the labels stay clean).
* `frame_t` (F,) and `base`, `wrist` (F, S, S, 3) uint8 every `--every` steps: the client's
  observation (both 256-px renders turned 180° and letterboxed to 224 by openpi-client's
  resize_with_pad) resized by the same resize_with_pad to the model's `--size`, which is what
  `vla serve` does to a 224-px frame for a model of that size.
* `prompt`, `task`, `init_state`, `bowl_xy`, `plate_xy` (object positions after settling, to
  say how far evaluation states are from training ones), `success`, `steps`.

  MUJOCO_GL=egl /work/venv/libero/bin/python tools/libero/collect.py --tasks 0,1,2,3,5,7,8 \
      --states 10-29 --out /work/data/libero_spatial
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np

import env as lenv
from expert import Expert


def parse_range(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def demo(e: lenv.LiberoEnv, state: int, size: int, every: int, noise: float, rng) -> dict:
    from openpi_client import image_tools

    e.reset(state, exact=False)
    obs, *_ = e.settle(render_last=True)
    bowl, plate = obs["akita_black_bowl_1_pos"][:2].copy(), obs["plate_1_pos"][:2].copy()
    expert = Expert()
    states, actions, frame_t, base, wrist = [], [], [], [], []
    t, done = 0, False
    while t < e.max_steps:
        a = expert.act(obs)
        if a is None:
            break
        if t % every == 0:
            o = lenv.observation(obs, e.prompt)
            frame_t.append(t)
            base.append(image_tools.resize_with_pad(o["observation/image"], size, size))
            wrist.append(image_tools.resize_with_pad(o["observation/wrist_image"], size, size))
        s = np.concatenate((obs["robot0_eef_pos"], lenv.quat2axisangle(obs["robot0_eef_quat"]),
                            obs["robot0_gripper_qpos"]))
        states.append(s)
        actions.append(a)
        executed = a.copy()
        if noise > 0:
            executed[:3] = np.clip(executed[:3] + rng.normal(0, noise, 3), -1, 1)
        obs, _, done, _ = e.step(executed, render=(t + 1) % every == 0)
        t += 1
        if done:
            break
    return {
        "state": np.asarray(states, np.float32), "action": np.asarray(actions, np.float32),
        "frame_t": np.asarray(frame_t, np.int32), "base": np.asarray(base, np.uint8),
        "wrist": np.asarray(wrist, np.uint8), "prompt": np.array(e.prompt), "task": np.int32(e.task_id),
        "init_state": np.int32(state), "bowl_xy": bowl, "plate_xy": plate,
        "success": np.bool_(bool(done) or e.check_success()), "steps": np.int32(t),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--tasks", default="0,1,2,3,5,7,8")
    ap.add_argument("--states", default="10-29", help="initial states, e.g. 10-29 (evaluation uses 0-9)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--size", type=int, default=64, help="the model's image size")
    ap.add_argument("--every", type=int, default=4, help="render every N steps")
    ap.add_argument("--noise", type=float, default=0.15, help="σ of the position noise on odd demonstrations")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for task in parse_range(a.tasks):
        todo = [s for s in parse_range(a.states)
                if not (out / f"task{task}_state{s}.npz").exists() and not (out / f"task{task}_state{s}.failed").exists()]
        if not todo:
            continue
        e = lenv.LiberoEnv(a.suite, task)
        for s in todo:
            t0 = time.perf_counter()
            rng = np.random.default_rng(1000 * task + s)
            d = demo(e, s, a.size, a.every, a.noise if s % 2 else 0.0, rng)
            name = out / f"task{task}_state{s}"
            if d["success"]:
                tmp = name.with_suffix(".tmp.npz")
                np.savez_compressed(tmp, **d)
                os.replace(tmp, name.with_suffix(".npz"))
            else:
                name.with_suffix(".failed").write_text(f"steps {int(d['steps'])}\n")
            print(f"task {task} state {s}: success={bool(d['success'])} steps={int(d['steps'])} "
                  f"frames={len(d['frame_t'])} ({time.perf_counter() - t0:.1f} s)", flush=True)
        e.close()


if __name__ == "__main__":
    main()
