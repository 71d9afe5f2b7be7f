"""Meta-World 3.1.1 environments for the closed-loop evaluation: headless rendering made
cheap, positions randomised per reset from a seed, the policy's state vector.

* Rendering as shipped is ~0.5 s a frame on llvmpipe (4096^2 shadow map, 4x MSAA); both are
  turned off here (`offsamples = 0`, shadow flag off, small shadow map).
* MT1's 50 fixed tasks are NOT used for evaluation: `_freeze_rand_vec = False` and
  `seeded_rand_vec = True` make every reset draw new object/goal positions from the env's
  own seeded RNG (`env.seed(seed)`), so a (task, seed) pair always gives the same sequence
  of positions. Demos use seeds from one range, evaluation from a disjoint one (held out).
* Success is `info["success"]` (Meta-World never sets `terminated`).
* The corner cameras render upside down: frames are flipped back (np.flipud).

Raw state (10 dims, Meta-World's observation layout, what collect.py stores): hand xyz (0:3),
gripper opening (3), first object xyz (4:7), goal xyz (36:39). The policy's state is
`state_features(raw)` (13 dims): hand xyz, gripper, object − hand, goal − object,
goal − hand. Relative coordinates because π0.5 reads the state as 256-bin text tokens: a tiny
model trained for half an hour on CPU did not learn to subtract two absolute positions read
from tokens (push success 20–30 % at every e with absolute positions).
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

STATE_INDEX = np.r_[0:7, 36:39]
STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper", "obj_x", "obj_y", "obj_z", "goal_x", "goal_y", "goal_z"]

PROMPTS = {
    "push-v3": "push the puck to the goal",
    "reach-v3": "reach the goal",
    "drawer-open-v3": "open the drawer",
    "button-press-topdown-v3": "press the button from the top",
    "drawer-close-v3": "close the drawer",
    "door-open-v3": "open the door",
}

DEFAULT_CAMERA = "corner2"
FLIPPED_CAMERAS = {"corner", "corner2", "corner3", "corner4"}


FEATURE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper", "obj-hand_x", "obj-hand_y", "obj-hand_z",
                 "goal-obj_x", "goal-obj_y", "goal-obj_z", "goal-hand_x", "goal-hand_y", "goal-hand_z"]


def raw_state(obs: np.ndarray) -> np.ndarray:
    return np.asarray(obs, dtype=np.float64)[STATE_INDEX].astype(np.float32)


def state_features(raw: np.ndarray) -> np.ndarray:
    """(..., 10) raw states -> (..., 13) policy states (see module doc)."""
    raw = np.asarray(raw, dtype=np.float32)
    hand, grip, obj, goal = raw[..., 0:3], raw[..., 3:4], raw[..., 4:7], raw[..., 7:10]
    return np.concatenate([hand, grip, obj - hand, goal - obj, goal - hand], axis=-1).astype(np.float32)


CAMERA = "observation.images.base_0_rgb"
STATE_FEATURES = [True]  # False for checkpoints trained with --raw-state (set from the model's config)


def request(env, obs: np.ndarray, frame: np.ndarray) -> dict:
    """The observation the harness sends `vla serve` (the openpi client's dict)."""
    return {CAMERA: frame, "observation.state": policy_state(obs, STATE_FEATURES[0]), "prompt": env.prompt}


def policy_state(obs: np.ndarray, features: bool = True) -> np.ndarray:
    raw = raw_state(obs)
    return state_features(raw) if features else raw


class Env:
    """One Meta-World v3 task with seeded, non-frozen positions and a cheap renderer."""

    def __init__(self, task: str, seed: int, size: int = 64, camera: str = DEFAULT_CAMERA, max_steps: int | None = None):
        import metaworld
        import mujoco

        self.task = task
        self.size = size
        self.camera = camera
        mt1 = metaworld.MT1(task, seed=seed)
        env = mt1.train_classes[task](render_mode="rgb_array", camera_name=camera, width=size, height=size)
        env.set_task(mt1.train_tasks[0])  # any task: only to satisfy assert_task_is_set
        env._freeze_rand_vec = False  # noqa: SLF001
        env.seeded_rand_vec = True
        env.seed(seed)
        env.model.vis.quality.offsamples = 0
        env.model.vis.quality.shadowsize = 0
        self.env = env
        self._mj = mujoco
        self._flags_set = False
        self.max_steps = min(max_steps or env.max_path_length, env.max_path_length)
        self.prompt = PROMPTS.get(task, task.removesuffix("-v3").replace("-", " "))

    def reset(self):
        obs, _ = self.env.reset()
        self.steps = 0
        return obs

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64)[:4], -1.0, 1.0)
        obs, reward, _terminated, truncated, info = self.env.step(a)
        self.steps += 1
        done = bool(truncated) or self.steps >= self.max_steps
        return obs, float(reward), bool(info["success"]), done, info

    def render(self) -> np.ndarray:
        """HxWx3 uint8 frame, upright."""
        img = self.env.render()
        if not self._flags_set:
            viewer = self.env.mujoco_renderer._get_viewer("rgb_array")  # noqa: SLF001
            viewer.scn.flags[self._mj.mjtRndFlag.mjRND_SHADOW] = 0
            viewer.scn.flags[self._mj.mjtRndFlag.mjRND_REFLECTION] = 0
            self._flags_set = True
            img = self.env.render()
        if self.camera in FLIPPED_CAMERAS:
            img = np.flipud(img)
        return np.ascontiguousarray(img, dtype=np.uint8)

    def qpos_arm(self) -> np.ndarray:
        """The Sawyer's 7 arm joint positions (for joint-velocity smoothness)."""
        return np.asarray(self.env.data.qpos[:7], dtype=np.float64).copy()

    def close(self):
        self.env.close()


def expert(task: str):
    from metaworld.policies import ENV_POLICY_MAP

    return ENV_POLICY_MAP[task]()
