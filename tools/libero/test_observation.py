"""env.observation against what openpi's LIBERO example computes, on real LIBERO frames.

Ground truth is built from independent pieces, not from a copy of the example's code:
* the env: LIBERO's stock `OffScreenRenderEnv`, made as openpi's `_get_libero_env` makes
  it, rendering both cameras at every step (as the example runs it);
* the images: `np.rot90(frame, 2)` (the example's `[::-1, ::-1]`) and the PyPI
  openpi-client's own `image_tools.resize_with_pad` / `image_tools.convert_to_uint8`;
* the axis-angle: scipy's `Rotation.from_quat(q).as_rotvec()` (mapped to the example's
  angle range, see `_axisangle_scipy`) and robosuite's `transform_utils.quat2axisangle`,
  which the example's `_quat2axisangle` says it was copied from;
* the keys: the four of the example's `element` dict (openpi commit 15a9616a).

Run in the venv of setup.sh:  MUJOCO_GL=egl /work/venv/libero/bin/python -m pytest tools/libero -q
"""
from __future__ import annotations

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np
import pytest

import env as lenv

SUITE = "libero_spatial"
TASKS = (0, 1)
# The keys of `element` in openpi's examples/libero/main.py.
EXAMPLE_KEYS = {"observation/image", "observation/wrist_image", "observation/state", "prompt"}
# Extra steps after settling (position deltas, rotation deltas, gripper): the on-request
# frame of the last one is compared with the stock env's.
MOVES = [[0.5, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0], [0.0, 0.5, -0.5, 0.0, 0.0, 0.2, 1.0], [0.0, 0.0, -0.5, 0.1, 0.0, 0.0, 1.0]]


def _axisangle_scipy(q):
    """Axis-angle of an (x, y, z, w) quaternion via scipy, in the example's convention.
    scipy returns the rotation vector with angle in [0, π] (it flips q to w >= 0); the example
    uses angle = 2 acos(w) on q as given, in [0, 2π]: for w < 0 that is the same rotation,
    written as the angle 2π - |r| about the opposite axis."""
    from scipy.spatial.transform import Rotation

    r = Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_rotvec()
    n = np.linalg.norm(r)
    if q[3] < 0 and n > 0:
        r = r * (1.0 - 2.0 * np.pi / n)
    return r


def _expected_image(frame):
    from openpi_client import image_tools

    rotated = np.ascontiguousarray(np.rot90(frame, 2))
    return image_tools.convert_to_uint8(image_tools.resize_with_pad(rotated, lenv.RESIZE, lenv.RESIZE))


class Pair:
    """The stock env (renders every step) and LiberoEnv (renders on request) side by side."""

    def __init__(self, task_id):
        self.ours = lenv.LiberoEnv(SUITE, task_id)
        self.task = self.ours.task
        self.stock = lenv.make_stock_env(self.task)
        init = self.ours.initial_states[0]
        # The example: env.reset(); obs = env.set_init_state(initial_states[0]); 10 dummy steps.
        self.stock.reset()
        obs = self.stock.set_init_state(init)
        for _ in range(lenv.NUM_STEPS_WAIT):
            obs, _, _, _ = self.stock.step(lenv.DUMMY_ACTION)
        self.stock_obs = obs
        self.ours.reset(0)
        self.ours_obs, _, _, _ = self.ours.settle()


@pytest.fixture(scope="module")
def pairs():
    made = {t: Pair(t) for t in TASKS}
    yield made
    for p in made.values():
        p.ours.close()
        p.stock.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_observation_matches_example(pairs, task_id):
    p = pairs[task_id]
    got = lenv.observation(p.ours_obs, p.task)
    ref = p.stock_obs

    assert set(got) == EXAMPLE_KEYS
    # The frames rendered on request are the stock env's frames, pixel for pixel.
    for k in lenv.IMAGE_KEYS:
        assert p.ours_obs[k].shape == (256, 256, 3) and p.ours_obs[k].dtype == np.uint8
        np.testing.assert_array_equal(p.ours_obs[k], ref[k])
        assert ref[k].std() > 10, f"{k} looks blank"

    for key, cam in (("observation/image", "agentview_image"), ("observation/wrist_image", "robot0_eye_in_hand_image")):
        img = got[key]
        assert img.shape == (224, 224, 3) and img.dtype == np.uint8
        np.testing.assert_array_equal(img, _expected_image(ref[cam]))

    state = got["observation/state"]
    assert state.shape == (8,) and state.dtype == np.float64
    np.testing.assert_array_equal(state[0:3], ref["robot0_eef_pos"])
    np.testing.assert_array_equal(state[6:8], ref["robot0_gripper_qpos"])
    from robosuite.utils.transform_utils import quat2axisangle as rs_quat2axisangle

    q = np.array(ref["robot0_eef_quat"])
    np.testing.assert_array_equal(state[3:6], rs_quat2axisangle(q.copy()))
    np.testing.assert_allclose(state[3:6], _axisangle_scipy(q), rtol=0, atol=1e-9)

    assert type(got["prompt"]) is str and got["prompt"] == p.task.language
    # observation() does not touch the env's arrays (the example's _quat2axisangle clips in place).
    np.testing.assert_array_equal(q, ref["robot0_eef_quat"])


def test_render_on_request_mid_episode(pairs):
    """After settling, a few non-trivial actions: ours renders only on the last one, and that
    frame and the proprioception equal the stock env's (which rendered every step)."""
    p = pairs[TASKS[0]]
    for i, a in enumerate(MOVES):
        last = i == len(MOVES) - 1
        ref, r_ref, d_ref, _ = p.stock.step(a)
        got, r_got, d_got, _ = p.ours.step(a, render=last)
        assert (r_got, d_got) == (r_ref, d_ref)
        for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos"):
            np.testing.assert_array_equal(got[k], ref[k])
        if not last:
            assert not set(lenv.IMAGE_KEYS) & set(got)
    for k in lenv.IMAGE_KEYS:
        np.testing.assert_array_equal(got[k], ref[k])
    o_got = lenv.observation(got, p.task)
    for key, cam in (("observation/image", "agentview_image"), ("observation/wrist_image", "robot0_eye_in_hand_image")):
        np.testing.assert_array_equal(o_got[key], _expected_image(ref[cam]))


def _fixture_poses(e):
    m = e.sim.model
    return np.concatenate([m.body_pos.ravel(), m.body_quat.ravel()])


def test_episode_order_matches_example(pairs):
    """openpi's episode 1 is the second reset after env.seed(7): the fixtures (placed from
    numpy's global RNG at each reset) must be where the stock env has them, in order and
    when episode 1 is asked for again (replayed from the remembered RNG state), even with
    the caller drawing from numpy's RNG in between."""
    p = pairs[TASKS[0]]
    ep0 = _fixture_poses(p.stock)
    p.stock.reset()
    p.stock.set_init_state(p.ours.initial_states[1])
    ref = _fixture_poses(p.stock)
    assert np.abs(ref - ep0).max() > 1e-4, "fixtures did not move between resets: test is vacuous"
    np.random.rand(17)  # a harness drawing random numbers must not shift the episodes
    p.ours.reset(1)
    np.testing.assert_array_equal(_fixture_poses(p.ours.env), ref)
    np.random.rand(3)
    p.ours.reset(1)
    np.testing.assert_array_equal(_fixture_poses(p.ours.env), ref)
    np.testing.assert_array_equal(p.ours.env.get_sim_state(), p.stock.get_sim_state())


@pytest.mark.parametrize(
    "q",
    [
        [1.0, 0.0, 0.0, 0.0],  # gripper straight down: 180° about x (w = 0)
        [0.99, 0.05, -0.02, -0.13],  # w < 0: angle > π in the example's convention
        [0.1, -0.2, 0.3, 0.927],
        [0.0, 0.0, 0.0, 1.0],  # identity -> zeros
    ],
)
def test_quat2axisangle_independent(q):
    q = np.asarray(q) / np.linalg.norm(q)
    np.testing.assert_allclose(lenv.quat2axisangle(q), _axisangle_scipy(q), rtol=0, atol=1e-9)


def test_smoke_dummy_steps():
    """A few dummy steps on one task, rendering only on the last."""
    e = lenv.LiberoEnv(SUITE, 2)
    try:
        obs = e.reset(0)
        assert not set(lenv.IMAGE_KEYS) & set(obs)
        for t in range(4):
            last = t == 3
            obs, reward, done, info = e.step(lenv.DUMMY_ACTION, render=last)
            assert bool(set(lenv.IMAGE_KEYS) <= set(obs)) == last
            assert not done
        el = e.observation(obs)
        assert set(el) == EXAMPLE_KEYS
        assert el["observation/image"].shape == (224, 224, 3)
        assert el["observation/state"].shape == (8,)
        assert np.isfinite(el["observation/state"]).all()
        assert e.max_steps == 220 and len(e.initial_states) == 50
    finally:
        e.close()


class FakePolicy:
    """A deterministic stand-in for the server: records what it was sent, answers chunks of
    10 small moves that depend on the request count."""

    def __init__(self):
        self.sent = []

    def infer(self, element):
        self.sent.append(element)
        k = len(self.sent)
        a = np.zeros((10, 7))
        a[:, 0] = 0.3 * (-1) ** k
        a[:, 2] = -0.2
        a[:, 6] = 1.0 if k % 2 else -1.0
        return {"actions": a}


def test_rollout_sends_what_the_example_sends():
    """rollout() against the example's loop run on the stock env (rendering every step): the
    same observations sent at the same steps. 12 policy steps, replanning every 5: 3 requests."""
    import collections

    task_id, max_steps = 0, 12
    ours = lenv.LiberoEnv(SUITE, task_id)
    stock = lenv.make_stock_env(ours.task)
    try:
        # The example's loop (main.py, eval_libero), on the stock env.
        ref_policy = FakePolicy()
        stock.reset()
        obs = stock.set_init_state(ours.initial_states[0])
        plan, t, sent_ref = collections.deque(), 0, []
        while t < max_steps + lenv.NUM_STEPS_WAIT:
            if t < lenv.NUM_STEPS_WAIT:
                obs, _, done, _ = stock.step(lenv.DUMMY_ACTION)
                t += 1
                continue
            if not plan:
                state = np.concatenate((obs["robot0_eef_pos"], _axisangle_scipy(obs["robot0_eef_quat"]), obs["robot0_gripper_qpos"]))
                sent_ref.append((_expected_image(obs["agentview_image"]), _expected_image(obs["robot0_eye_in_hand_image"]), state))
                plan.extend(ref_policy.infer(None)["actions"][: lenv.REPLAN_STEPS])
            obs, _, done, _ = stock.step(plan.popleft().tolist())
            if done:
                break
            t += 1
        ref_final = obs

        policy = FakePolicy()
        renders, step = [], ours.step

        def counting_step(action, render=False):
            renders.append(render)
            return step(action, render=render)

        ours.step = counting_step
        res = lenv.rollout(ours, 0, policy.infer, max_steps=max_steps)
        # Rendered only where an observation is sent: last settling step, policy steps 4 and 9.
        assert len(renders) == lenv.NUM_STEPS_WAIT + max_steps
        assert [i for i, r in enumerate(renders) if r] == [9, 14, 19]
        assert res == {"success": False, "steps": max_steps, "requests": 3, "error": None}
        assert len(policy.sent) == len(sent_ref) == 3
        for got, (img, wrist, state) in zip(policy.sent, sent_ref):
            assert set(got) == EXAMPLE_KEYS and got["prompt"] == ours.task.language
            np.testing.assert_array_equal(got["observation/image"], img)
            np.testing.assert_array_equal(got["observation/wrist_image"], wrist)
            np.testing.assert_allclose(got["observation/state"], state, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(ours.env.get_sim_state(), stock.get_sim_state())
        np.testing.assert_array_equal(ours.env.env._get_observations()["robot0_eef_pos"], ref_final["robot0_eef_pos"])
    finally:
        ours.close()
        stock.close()
