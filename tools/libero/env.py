"""LIBERO task environments for the closed-loop harness, with openpi's conventions.

Everything here follows openpi's own LIBERO client, `examples/libero/main.py` in the openpi
repository (read at commit 15a9616a00943ada6c20a0f158e3adb39df2ccac):

* the environment is LIBERO's `OffScreenRenderEnv` made from the task's BDDL file
  (`get_libero_path("bddl_files") / task.problem_folder / task.bddl_file`), both cameras
  (agentview, robot0_eye_in_hand) at 256x256, `env.seed(7)`; an episode is `env.reset()`
  then `env.set_init_state(initial_states[episode])`, one of the task's 50 fixed states;
* the first 10 steps are the dummy action `[0]*6 + [-1]` (objects settle), then up to the
  suite's step limit (`MAX_STEPS`) of policy actions; success is the env's `done`;
* the observation sent to the policy is `observation(obs, task)`: both frames rotated 180°
  (`[::-1, ::-1]`: robosuite renders in OpenGL's bottom-up convention), letterboxed to
  224x224 by `openpi_client.image_tools.resize_with_pad` and `convert_to_uint8`; the state
  is end-effector position (3), the axis-angle of its quaternion (3, `quat2axisangle`) and
  the two gripper finger joints (2), float64; the prompt is the task's language.

Rendering only when asked. robosuite renders both cameras inside every `env.step` (~0.4 s
on this machine's llvmpipe, against ~50 ms for the physics). `LiberoEnv` replaces the two
camera observables' sensors by gates: when the step is not asked to render, the sensor
returns a blank frame instead of calling `sim.render`, and the step's observation has no
image keys. Everything else (the observables' sampling clock, the physics, the order of
calls) is what the stock env does, so a frame rendered on request is the frame the stock
env, rendering at every step, gives at that step: test_observation.py checks it pixel for
pixel. (robosuite samples observables on the first physics substep of an env step, not
after the last one, so rendering "after the step" would not give the same frame; the gate
keeps robosuite's own timing.)

The fixtures' poses are random. Each (hard) `env.reset()` re-samples the placement of the
BDDL fixtures (e.g. libero_spatial's wooden cabinet and flat stove move by ~1 cm and turn a
little) from numpy's *global* RNG, and the fixed initial states only set joint positions, so
they do not undo it ("seed seems to affect object positions even when using fixed initial
state", says openpi). In openpi's example, episode k of a task is therefore the (k+1)-th
reset after `env.seed(7)` (= `np.random.seed(7)`); steps and `set_init_state` draw nothing.
`LiberoEnv` keeps that stream private (it swaps its own RNG state in around each reset and
gives the caller's back), so episode k here is openpi's episode k whatever else uses numpy's
RNG, when episodes are run in order 0, 1, 2, ...; asked for another order it replays the
resets before it (exact, ~8 s a reset), remembering the RNG state before each episode.
"""
from __future__ import annotations

import math
import os
import pathlib
from typing import Any, Mapping

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

# openpi examples/libero/main.py
DUMMY_ACTION = [0.0] * 6 + [-1.0]
NUM_STEPS_WAIT = 10
RESOLUTION = 256  # LIBERO_ENV_RESOLUTION: what the training data was rendered at
RESIZE = 224  # Args.resize_size
REPLAN_STEPS = 5  # Args.replan_steps
SEED = 7  # Args.seed
MAX_STEPS = {  # per suite, policy steps after the NUM_STEPS_WAIT settling steps
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}
CAMERAS = ("agentview", "robot0_eye_in_hand")
IMAGE_KEYS = tuple(f"{c}_image" for c in CAMERAS)
OBS_KEYS = ("observation/image", "observation/wrist_image", "observation/state", "prompt")


def quat2axisangle(quat) -> np.ndarray:
    """openpi's `_quat2axisangle` (itself robosuite's `transform_utils.quat2axisangle`):
    (x, y, z, w) quaternion -> axis * angle, angle = 2 acos(w) in [0, 2π] (no sign
    canonicalisation). Unlike those two, it does not clip the caller's array in place."""
    q = np.array(quat, dtype=np.float64)
    q[3] = min(max(q[3], -1.0), 1.0)
    den = np.sqrt(1.0 - q[3] * q[3])
    if math.isclose(den, 0.0):
        return np.zeros(3)
    return (q[:3] * 2.0 * math.acos(q[3])) / den


def prompt_of(task) -> str:
    """A LIBERO `Task` (its `.language`) or a string."""
    return str(task if isinstance(task, str) else task.language)


def observation(obs: Mapping[str, Any], task, resize: int = RESIZE) -> dict:
    """The dict openpi's LIBERO example sends to the policy server, from a LIBERO observation
    that holds both camera frames (a step made with `render=True`)."""
    from openpi_client import image_tools

    missing = [k for k in IMAGE_KEYS if k not in obs]
    if missing:
        raise KeyError(f"observation needs a rendered step; missing {missing}")
    img = np.ascontiguousarray(obs["agentview_image"][::-1, ::-1])
    wrist = np.ascontiguousarray(obs["robot0_eye_in_hand_image"][::-1, ::-1])
    img = image_tools.convert_to_uint8(image_tools.resize_with_pad(img, resize, resize))
    wrist = image_tools.convert_to_uint8(image_tools.resize_with_pad(wrist, resize, resize))
    state = np.concatenate(
        (obs["robot0_eef_pos"], quat2axisangle(obs["robot0_eef_quat"]), obs["robot0_gripper_qpos"])
    )
    return {
        "observation/image": img,
        "observation/wrist_image": wrist,
        "observation/state": state,
        "prompt": prompt_of(task),
    }


def get_suite(suite_name: str):
    from libero.libero import benchmark

    return benchmark.get_benchmark_dict()[suite_name]()


def bddl_path(task) -> pathlib.Path:
    from libero.libero import get_libero_path

    return pathlib.Path(get_libero_path("bddl_files")) / task.problem_folder / task.bddl_file


def make_stock_env(task, resolution: int = RESOLUTION, seed: int = SEED):
    """The env exactly as openpi's `_get_libero_env` makes it (renders at every step)."""
    from libero.libero.envs import OffScreenRenderEnv

    env = OffScreenRenderEnv(bddl_file_name=bddl_path(task), camera_heights=resolution, camera_widths=resolution)
    env.seed(seed)
    return env


class LiberoEnv:
    """One task of a LIBERO suite: `reset(episode)` puts one of its fixed initial states,
    `step(action, render=...)` renders both cameras only when asked."""

    def __init__(self, suite_name: str, task_id: int, resolution: int = RESOLUTION, seed: int = SEED):
        import robosuite.macros

        # The 180° rotation in `observation` assumes robosuite's default image convention.
        assert robosuite.macros.IMAGE_CONVENTION == "opengl", robosuite.macros.IMAGE_CONVENTION
        self.suite_name = suite_name
        self.task_id = task_id
        self.suite = get_suite(suite_name)
        self.task = self.suite.get_task(task_id)
        self.prompt = prompt_of(self.task)
        self.initial_states = self.suite.get_task_init_states(task_id)  # (50, n) float64
        self.max_steps = MAX_STEPS[suite_name]
        self.resolution = resolution
        self.seed = seed
        self._blank = np.zeros((resolution, resolution, 3), dtype=np.uint8)
        self._render = True
        caller = np.random.get_state()
        try:
            self.env = make_stock_env(self.task, resolution, seed)  # env.seed = np.random.seed
            # _rng_before[k]: numpy's RNG state just before openpi's reset for episode k.
            self._rng_before = {0: np.random.get_state()}
            # demonstrations' stream (reset(exact=False)): seeded apart from openpi's
            np.random.seed(seed + 1_000_003)
            self._rng_free = np.random.get_state()
        finally:
            np.random.set_state(caller)
        self._gate_cameras()

    # -- rendering gate -------------------------------------------------------------------
    def _gate_cameras(self):
        from robosuite.utils.observables import sensor

        inner = self.env.env
        for name in IMAGE_KEYS:
            observable = inner._observables[name]
            real = getattr(observable._sensor, "_libero_real", observable._sensor)

            def gated(obs_cache, _real=real):
                return _real(obs_cache) if self._render else self._blank

            gated = sensor(modality=real.__modality__)(gated)
            gated._libero_real = real
            self._render = False  # set_sensor probes the sensor once: no render for that
            inner.modify_observable(name, "sensor", gated)

    def _finish(self, obs, render: bool):
        obs = dict(obs)
        if not render:
            for k in IMAGE_KEYS:
                obs.pop(k, None)
        return obs

    # -- episode --------------------------------------------------------------------------
    def reset(self, episode: int = 0, render: bool = False, exact: bool = True) -> dict:
        """`env.reset()` then the fixed initial state `episode` (0..49), as openpi does, with
        the fixtures where openpi's episode `episode` has them (see the module doc). With
        `exact=False` the fixtures take the next draw of this env's stream instead (no replay:
        for demonstrations, whose fixtures need not be openpi's)."""
        caller = np.random.get_state()
        try:
            if not exact:
                np.random.set_state(self._rng_free)
                self.env.reset()
                self._rng_free = np.random.get_state()
            else:
                known = max(k for k in self._rng_before if k <= episode)
                if known < episode:
                    import warnings

                    warnings.warn(f"episode {episode} out of order: replaying {episode - known} resets (~8 s each)")
                np.random.set_state(self._rng_before[known])
                for k in range(known, episode + 1):
                    self.env.reset()  # a hard reset rebuilds the sim and the observables' sensors
                    self._rng_before[k + 1] = np.random.get_state()
        finally:
            np.random.set_state(caller)
        self._gate_cameras()
        self._render = render
        obs = self.env.set_init_state(self.initial_states[episode])
        self._render = False
        return self._finish(obs, render)

    def step(self, action, render: bool = False):
        """One env step; with `render` the observation holds both 256-px frames."""
        self._render = render
        try:
            obs, reward, done, info = self.env.step(list(np.asarray(action, dtype=np.float64)))
        finally:
            self._render = False
        return self._finish(obs, render), reward, done, info

    def settle(self, render_last: bool = True):
        """openpi's NUM_STEPS_WAIT dummy steps; renders only on the last one."""
        out = None
        for t in range(NUM_STEPS_WAIT):
            out = self.step(DUMMY_ACTION, render=render_last and t == NUM_STEPS_WAIT - 1)
        return out

    def observation(self, obs) -> dict:
        return observation(obs, self.prompt)

    def check_success(self) -> bool:
        return bool(self.env.check_success())

    def close(self):
        self.env.close()


def rollout(env: LiberoEnv, episode: int, infer, replan_steps: int = REPLAN_STEPS, max_steps: int | None = None) -> dict:
    """One episode with openpi's example loop: reset to initial state `episode`, the 10 dummy
    steps, then up to `max_steps` (default: the suite's) policy steps; when the action plan is
    empty, `infer(observation(obs, prompt))` (e.g. `WebsocketClientPolicy.infer`) and its
    reply's `actions[:replan_steps]` are queued; success is the env's `done`. Renders only on
    the steps whose observation is sent (the last settling step, and each step that empties
    the plan). An exception from the policy or the env ends the episode as a failure, as in
    the example (its message is in the result)."""
    import collections

    max_steps = env.max_steps if max_steps is None else max_steps
    env.reset(episode)
    obs = None
    for t in range(NUM_STEPS_WAIT):
        obs, _, _, _ = env.step(DUMMY_ACTION, render=t == NUM_STEPS_WAIT - 1)
    plan = collections.deque()
    steps = requests = 0
    error = None
    try:
        while steps < max_steps:
            if not plan:
                chunk = infer(observation(obs, env.prompt))["actions"]
                requests += 1
                assert len(chunk) >= replan_steps, f"replan every {replan_steps} steps, but the chunk has {len(chunk)}"
                plan.extend(chunk[:replan_steps])
            action = np.asarray(plan.popleft())
            obs, _, done, _ = env.step(action.tolist(), render=not plan and steps + 1 < max_steps)
            if done:
                return {"success": True, "steps": steps + 1, "requests": requests, "error": None}
            steps += 1
    except Exception as e:  # noqa: BLE001 - the example logs and ends the episode
        error = f"{type(e).__name__}: {e}"
    return {"success": False, "steps": steps, "requests": requests, "error": error}


def _main():
    """Time a few steps: python env.py [suite] [task] [steps]."""
    import sys
    import time

    suite = sys.argv[1] if len(sys.argv) > 1 else "libero_spatial"
    task_id = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 10
    t0 = time.perf_counter()
    env = LiberoEnv(suite, task_id)
    t1 = time.perf_counter()
    env.reset(0)
    t2 = time.perf_counter()
    env.step(DUMMY_ACTION)  # first step: numba compiles robosuite's controller code
    t3 = time.perf_counter()
    phys, rend = [], []
    for i in range(n):
        s = time.perf_counter()
        env.step(DUMMY_ACTION, render=False)
        phys.append(time.perf_counter() - s)
        s = time.perf_counter()
        obs, *_ = env.step(DUMMY_ACTION, render=True)
        rend.append(time.perf_counter() - s)
    s = time.perf_counter()
    env.observation(obs)
    t4 = time.perf_counter() - s
    med = lambda xs: sorted(xs)[len(xs) // 2] * 1e3
    print(f"{suite} task {task_id}: make {t1 - t0:.1f} s, reset {t2 - t1:.1f} s, first step {t3 - t2:.1f} s")
    print(f"step without render: median {med(phys):.0f} ms (min {min(phys) * 1e3:.0f}, max {max(phys) * 1e3:.0f}), n={n}")
    print(f"step with both cameras: median {med(rend):.0f} ms (min {min(rend) * 1e3:.0f}, max {max(rend) * 1e3:.0f}), n={n}")
    print(f"observation(): {t4 * 1e3:.1f} ms")


if __name__ == "__main__":
    _main()
