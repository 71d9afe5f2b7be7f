"""Scripted expert for libero_spatial ("pick up the black bowl … and place it on the plate":
every task of the suite moves `akita_black_bowl_1` onto `plate_1`), from the simulator's object
poses, through LIBERO's own OSC_POSE controller (delta actions: 1.0 = 5 cm of target offset a
step; gripper -1 open, +1 closed). No rendering, no policy: it makes the demonstrations
(collect.py) and checks that the environment, the fixed initial states, the controller and the
success check work together.

The Panda's fingers close along world y, and the bowl (~11 cm across) is wider than the
gripper opens (8 cm), so it pinches the bowl's wall on its -y side: above it, down, close,
lift, over the plate, down, open. Success is the env's own `done` / `check_success()`.
Measured per task (3 initial states each, 2026-12-21): tasks 0, 1, 2, 3, 5, 7, 8 3/3; 6 and 9
1/3; 4 (the bowl in the cabinet's top drawer: approached from above it hits the cabinet) 0/3.

    MUJOCO_GL=egl /work/venv/libero/bin/python tools/libero/expert.py [episodes=20] [tasks=0]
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
SOLVED = (0, 1, 2, 3, 5, 7, 8)  # the libero_spatial tasks the expert solves 3/3 (above)


class Expert:
    """Stateful: `act(obs)` gives the next 7-d action from the current observation (object
    poses read at the first call, as the plan's targets), `None` once the plan is done."""

    def __init__(self, tol: float = 0.01, limit: int = 60):
        self.tol, self.limit = tol, limit
        self.phase = 0
        self.count = 0
        self.targets = None

    def _plan(self, obs):
        bowl = obs["akita_black_bowl_1_pos"] + WALL
        plate = obs["plate_1_pos"] + WALL
        up = np.array([0, 0, 0.12])
        # (kind, target or hold length, gripper, tolerance)
        return [
            ("go", bowl + up, -1, self.tol),
            ("go", bowl + [0, 0, GRASP_Z], -1, 0.005),
            ("hold", 12, 1, None),
            ("go", bowl + [0, 0, 0.15], 1, self.tol),
            ("go", plate + [0, 0, 0.15], 1, self.tol),
            ("go", plate + [0, 0, 0.07], 1, self.tol),
            ("hold", 15, -1, None),
        ]

    def act(self, obs):
        if self.targets is None:
            self.targets = self._plan(obs)
        while self.phase < len(self.targets):
            kind, target, grip, tol = self.targets[self.phase]
            if kind == "go":
                d = target - obs["robot0_eef_pos"]
                if np.linalg.norm(d) >= tol and self.count < self.limit:
                    self.count += 1
                    return np.r_[np.clip(GAIN * d, -1, 1), 0, 0, 0, grip]
            elif self.count < target:
                self.count += 1
                return np.array([0.0] * 6 + [grip])
            self.phase, self.count = self.phase + 1, 0
        return None


def run_episode(e: lenv.LiberoEnv, episode: int):
    e.reset(episode)
    obs, *_ = e.settle(render_last=False)
    expert = Expert()
    steps = 0
    while steps < e.max_steps and (a := expert.act(obs)) is not None:
        obs, _, done, _ = e.step(a)
        steps += 1
        if done:
            break
    return e.check_success() and steps <= e.max_steps, steps


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    tasks = [int(t) for t in sys.argv[2].split(",")] if len(sys.argv) > 2 else [0]
    for task in tasks:
        e = lenv.LiberoEnv("libero_spatial", task)
        ok = 0
        for ep in range(n):
            t0 = time.perf_counter()
            success, steps = run_episode(e, ep)
            ok += success
            print(f"task {task} episode {ep}: success={success} steps={steps} ({time.perf_counter() - t0:.1f} s)",
                  flush=True)
        print(f"libero_spatial task {task}: {ok}/{n} (limit {e.max_steps} steps after {lenv.NUM_STEPS_WAIT} settling)",
              flush=True)
        e.close()


if __name__ == "__main__":
    main()
