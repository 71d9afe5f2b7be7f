"""Scripted expert for libero_spatial task 0 ("pick up the black bowl between the plate and
the ramekin and place it on the plate"), from the simulator's object poses, through LIBERO's
own OSC_POSE controller (delta actions: 1.0 = 5 cm of target offset a step; gripper -1 open,
+1 closed). A probe that the environment, the fixed initial states, the controller and the
success check work together: no rendering, no policy.

The Panda's fingers close along world y, and the bowl (~11 cm across) is wider than the
gripper opens (8 cm), so it pinches the bowl's wall on its -y side: above it, down, close,
lift, over the plate, down, open. Success is the env's own `done` / `check_success()`.

    MUJOCO_GL=egl /work/venv/libero/bin/python tools/libero/expert.py [episodes=20]
"""
from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np

import env as lenv

WALL = np.array([0.0, -0.045, 0.0])  # from the bowl's origin to its wall, along the fingers
GRASP_Z = 0.035  # end-effector height above the bowl's origin when closing
GAIN = 10.0  # action = clip(GAIN * position error [m]); 1.0 is the controller's 5 cm


def run_episode(e: lenv.LiberoEnv, episode: int):
    e.reset(episode)
    obs, *_ = e.settle(render_last=False)
    steps = 0

    def go(target, grip, tol=0.01, limit=60):
        nonlocal obs, steps
        for _ in range(limit):
            d = target - obs["robot0_eef_pos"]
            if np.linalg.norm(d) < tol:
                return False
            obs, _, done, _ = e.step(np.r_[np.clip(GAIN * d, -1, 1), 0, 0, 0, grip])
            steps += 1
            if done:
                return True
        return False

    def hold(grip, n):
        nonlocal obs, steps
        for _ in range(n):
            obs, _, done, _ = e.step([0.0] * 6 + [grip])
            steps += 1
            if done:
                return True
        return False

    bowl = obs["akita_black_bowl_1_pos"] + WALL
    plate = obs["plate_1_pos"] + WALL
    up = np.array([0, 0, 0.12])
    phases = [
        lambda: go(bowl + up, -1),
        lambda: go(bowl + [0, 0, GRASP_Z], -1, tol=0.005),
        lambda: hold(1, 12),
        lambda: go(bowl + [0, 0, 0.15], 1),
        lambda: go(plate + [0, 0, 0.15], 1),
        lambda: go(plate + [0, 0, 0.07], 1),
        lambda: hold(-1, 15),
    ]
    for phase in phases:
        if phase() or steps >= e.max_steps:
            break
    return e.check_success() and steps <= e.max_steps, steps


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    e = lenv.LiberoEnv("libero_spatial", 0)
    ok = 0
    for ep in range(n):
        t0 = time.perf_counter()
        success, steps = run_episode(e, ep)
        ok += success
        print(f"episode {ep}: success={success} steps={steps} ({time.perf_counter() - t0:.1f} s)", flush=True)
    print(f"libero_spatial task 0: {ok}/{n} (limit {e.max_steps} steps after {lenv.NUM_STEPS_WAIT} settling)")
    e.close()


if __name__ == "__main__":
    main()
