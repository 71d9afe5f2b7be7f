"""The asynchronous closed-loop protocol of the harness (`--async-delay D`): the simulator keeps
stepping while the server computes, with the engine's AsyncRunner rules emulated in ticks."""
from __future__ import annotations

import math
import time

import numpy as np

import mwenv

# --- asynchronous protocol (`--async-delay D`) -------------------------------------------------
# The engine's AsyncRunner rules (crates/horizon/README.md, "Real-time execution"), emulated
# deterministically in ticks: the simulator is paused while the server computes, and the reply
# is merged `delay` ticks after the request, delay = ceil(round trip / 12.5 ms) + D.

OVERLAP_WEIGHTS = {"rtc": None, "latest_only": None, "weighted_average": (0.3, 0.7),
                   "average": (0.5, 0.5), "conservative": (0.7, 0.3)}


def parse_async(strategy: str):
    """`SERVER_STRATEGY[@INTERVENTION]+OVERLAP/TRIGGER` -> (server strategy, overlap, trigger).
    TRIGGER: `threshold:THETA` | `horizon` | `horizon-da[:SLACK]` (the engine's delay-aware rule)."""
    server, sep, spec = strategy.partition("+")
    if not sep:
        return strategy, None, None
    overlap, _, trig = spec.partition("/")
    if overlap not in OVERLAP_WEIGHTS:
        raise SystemExit(f"harness: overlap {overlap!r} is one of {sorted(OVERLAP_WEIGHTS)}")
    trig = trig or "threshold:0.5"
    if trig.startswith("threshold:"):
        theta = float(trig.split(":", 1)[1])
        assert 0.0 <= theta <= 1.0, trig
        trigger = ("threshold", theta)
    elif trig == "horizon":
        trigger = ("horizon", False, 0)
    elif trig.startswith("horizon-da"):
        _, _, slack = trig.partition(":")
        trigger = ("horizon", True, int(slack or 0))
    else:
        raise SystemExit(f"harness: trigger {trig!r} is threshold:THETA, horizon or horizon-da[:SLACK]")
    return server, overlap, trigger


def switch_plan(e: int, p: int, f: int, d: int, delay_aware: bool, slack: int) -> tuple[int, int]:
    """(switch index e', request index r). Delay-aware: the engine's `delay_aware_switch`,
    e' = min(max(min(e, p − slack), f + d), p), r = max(e' − d, f). Plain: e' = e (the
    reply's horizon as it is), r = max(e − d, f)."""
    d = max(d, 1)
    if delay_aware:
        e2 = min(max(min(e, max(p - slack, 0)), f + d), p)
    else:
        e2 = min(e, p)
    return e2, max(e2 - d, f)


def run_episode_async(policy, env: mwenv.Env, seed: int, max_steps: int, strategy: str, delay_ticks: int,
                      delay_window: int = 10, wall_ticks_fixed: int | None = None) -> dict:
    from openpi_client import image_tools

    _server, overlap, trigger = parse_async(strategy)
    size = policy.get_server_metadata()["image_resolution"]
    period_ms = 1e3 * float(env.env.dt)  # 12.5 ms
    env.env.seed(seed)
    obs = env.reset()
    dt = float(env.env.dt)
    q_prev, v_prev = env.qpos_arm(), None
    vel, jerk = [], []
    executed = []       # x[t]: the action executed at tick t (held ticks included)
    queue = []          # [timestep, row] in execution order
    delays = []         # measured delays (ticks), the estimator's window is the last `delay_window`
    chunks = []
    rtt, infer_ms, reach = [], [], []
    state = {"latest": None, "max_chunk": 0, "gripper": -1.0}
    steps, success, done = 0, False, False

    def request(prefix_rows):
        frame = image_tools.resize_with_pad(env.render(), size[0], size[1])
        req = mwenv.request(env, obs, frame)
        est = max(delays[-delay_window:]) if delays else 1
        if prefix_rows is not None:
            req["rtc_prefix"] = np.asarray(prefix_rows, dtype=np.float32)
            req["rtc_delay"] = int(est)
        t0 = time.perf_counter()
        reply = policy.infer(req)
        ms = (time.perf_counter() - t0) * 1e3
        rtt.append(ms)
        timing = reply.get("policy_timing") or {}
        if "infer_ms" in timing:
            infer_ms.append(float(timing["infer_ms"]))
        reach.append(float(np.linalg.norm(obs[4:7] - obs[0:3])))
        wall_ticks = wall_ticks_fixed if wall_ticks_fixed is not None else max(1, math.ceil(ms / period_ms))
        return {"reply": reply, "ms": ms, "wall_ticks": wall_ticks, "delay": wall_ticks + delay_ticks,
                "guide_rows": None if prefix_rows is None else len(prefix_rows),
                "guide_delay": None if prefix_rows is None else int(est)}

    def merge(job, tick, obs_ts, warm):
        nonlocal queue
        actions = np.asarray(job["reply"]["actions"], dtype=np.float32)
        p = actions.shape[0]
        h = int(job["reply"]["execution_horizon"])
        latest = state["latest"]
        stale = 0 if latest is None else min(max(latest + 1 - obs_ts, 0), p)
        old = {ts: row for ts, row in queue}
        w = OVERLAP_WEIGHTS[overlap]
        rows = []
        for i in range(stale, p):
            new = actions[i]
            if w is not None and obs_ts + i in old:
                new = np.float32(w[0]) * old[obs_ts + i] + np.float32(w[1]) * new
            rows.append([obs_ts + i, new.astype(np.float32)])
        queue = rows
        delays.append(job["delay"])
        est = max(delays[-delay_window:])
        state["max_chunk"] = max(state["max_chunk"], p)
        if trigger[0] == "horizon":
            e2, r = switch_plan(h, p, stale, est, trigger[1], trigger[2])
        else:  # recorded for comparison, as the engine does under the threshold trigger
            e2, r = switch_plan(h, p, stale, est, True, 0)
        chunks.append({"request_tick": job["tick"], "arrival_tick": tick, "warm_start": warm,
                       "delay": job["delay"], "wall_ticks": job["wall_ticks"], "injected_ticks": delay_ticks,
                       "rtt_ms": round(job["ms"], 2), "delay_estimate": est, "obs_timestep": obs_ts, "p": p,
                       "horizon": h, "stale": stale, "switch_index": e2, "request_index": r,
                       "guide_rows": job["guide_rows"], "guide_delay": job["guide_delay"],
                       "executed": 0, "overrun": 0, "late_ticks": 0, "velocity_jump": None})

    # Warm start (the engine's `wait_ready`): the first chunk is waited for, the arm has not moved.
    first = request(None)
    first["tick"] = 0
    merge(first, 0, 0, True)
    inflight = None
    while steps < max_steps and not success and not done:
        t = steps
        arrived = False
        if inflight is not None and inflight["arrival"] <= t:
            merge(inflight, t, inflight["obs_ts"], False)
            inflight, arrived = None, True
        cur = chunks[-1]
        if queue:
            ts, a = queue.pop(0)
            state["latest"] = ts
            cur["executed"] += 1
            if ts - cur["obs_timestep"] >= cur["switch_index"]:
                cur["overrun"] += 1
            a = np.asarray(a, dtype=np.float32)
            held = False
            state["gripper"] = float(np.clip(a[3], -1, 1))
        else:
            # Late: hold the pose (Meta-World's actions are displacements: zero xyz, last gripper).
            a = np.array([0.0, 0.0, 0.0, state["gripper"]], dtype=np.float32)
            cur["late_ticks"] += 1
            held = True
        executed.append(a)
        if arrived and not cur["warm_start"] and len(executed) >= 3:
            x = np.asarray(executed[-3:], dtype=np.float64)
            cur["velocity_jump"] = float(np.linalg.norm(x[2] - 2 * x[1] + x[0]))
        if inflight is None:
            if not queue:
                go = True
            elif trigger[0] == "threshold":
                go = len(queue) / state["max_chunk"] <= trigger[1]
            else:
                go = held or (state["latest"] - cur["obs_timestep"] >= cur["request_index"])
            if go:
                prefix = ([a] + [row for _, row in queue])[: cur["p"]] if overlap == "rtc" else None
                job = request(prefix)
                job["tick"] = t
                job["obs_ts"] = state["latest"] if state["latest"] is not None else 0
                job["arrival"] = t + job["delay"]
                inflight = job
        obs, _r, success, done, _info = env.step(a.astype(np.float64))
        steps += 1
        q = env.qpos_arm()
        v = (q - q_prev) / dt
        vel.append(float(np.linalg.norm(v)))
        if v_prev is not None:
            jerk.append(float(np.linalg.norm(v - v_prev) / dt))
        q_prev, v_prev = q, v
    jumps = [c["velocity_jump"] for c in chunks if c["velocity_jump"] is not None]
    return {
        "seed": seed, "success": bool(success), "steps": steps, "chunks": len(chunks),
        "horizons": [c["horizon"] for c in chunks],
        "rtt_ms_mean": float(np.mean(rtt)), "infer_ms_mean": float(np.mean(infer_ms)) if infer_ms else None,
        "vel_mean": float(np.mean(vel)) if vel else 0.0, "jerk_mean": float(np.mean(jerk)) if jerk else 0.0,
        "stall_ticks": 0, "hand_object_m": reach,
        "late_ticks": int(sum(c["late_ticks"] for c in chunks)),
        "velocity_jump_mean": float(np.mean(jumps)) if jumps else None,
        "delay_mean": float(np.mean([c["delay"] for c in chunks if not c["warm_start"]])) if len(chunks) > 1 else None,
        "wall_ticks_mean": float(np.mean([c["wall_ticks"] for c in chunks])),
        "unanswered_request": inflight is not None,
        "async_chunks": chunks,
    }
