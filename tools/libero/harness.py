"""Closed-loop LIBERO against `vla serve`, through the unchanged PyPI openpi-client, with the
conventions of openpi's LIBERO example (tools/libero/env.py has them and test_observation.py
proves the observation equal to the example's).

For every strategy a `vla serve --model M --strategy S --seed SEED --port 0 --camera-map …` is
started (openpi's LIBERO keys `observation/image` and `observation/wrist_image` feed the
checkpoint's base_0_rgb and left_wrist_0_rgb, as openpi's LiberoInputs puts them; the right
wrist, when the checkpoint has one, is masked), `WebsocketClientPolicy` connects, and for every
task the episodes run on the task's fixed initial states in order (episode k = openpi's
episode k: the same fixtures, see env.py): reset, the 10 settling steps, then until success
or the suite's step limit: when the plan is empty the client renders both cameras, sends
{observation/image, observation/wrist_image, observation/state, prompt} and queues the reply's
first `execution_horizon` actions (openpi's example executes a fixed 5: that is `static:5`).
Rendering happens only on the steps whose observation is sent.

`--latency D`: the synchronous robot: each request costs D control ticks (LIBERO's 20 Hz: 50 ms
a tick) during which the arm holds (zero delta, the last gripper command); those ticks count
against the step limit.

Per episode: success, steps, chunks, horizons, client round trip and server `infer_ms`,
joint-velocity smoothness of the Panda's 7 joints, stalled ticks, and the hand-to-bowl
distance at each request (contact vs free motion). Results go to OUT/results.json in the
Meta-World harness's layout (cells `TASK|STRATEGY`), so tools/eval/report.py writes the
report, the static curve and the horizon box plot.

  MUJOCO_GL=egl /work/venv/libero/bin/python tools/libero/harness.py --model weights/libero-spatial-p50 \
      --tasks 0,1,2 --states 0-4 --out /tmp/libero --strategies static:5 static:50 autohorizon
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

import env as lenv  # noqa: E402
from collect import parse_range  # noqa: E402


def _meta_world_harness():
    """tools/eval/harness.py (server, records, summary), loaded under another name: both folders
    have a harness.py and a collect.py. It puts tools/eval on sys.path (for report.py too)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("mw_harness", HERE.parent / "eval" / "harness.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_mw = _meta_world_harness()
Server, ask, binary_info, close_cell, commit, default_strategies, machine = (
    _mw.Server, _mw.ask, _mw.binary_info, _mw.close_cell, _mw.commit, _mw.default_strategies, _mw.machine)

# openpi's LIBERO example keys -> the cameras openpi's LiberoInputs fills (vla serve --camera-map)
CAMERA_MAP = ["--camera-map", "observation/image=base_0_rgb", "--camera-map", "observation/wrist_image=left_wrist_0_rgb"]
# ... -> the cameras of checkpoints trained on lerobot's LIBERO datasets (observation.images.image, .wrist_image)
LEROBOT_DATASET_MAP = ["--camera-map", "observation/image=image", "--camera-map", "observation/wrist_image=wrist_image"]


def camera_map_for(model: str | Path) -> list[str]:
    """The --camera-map options for a checkpoint, from its config.json's cameras: π0.5's slots
    (openpi's conversions, whose config lists no features, and lerobot's pi05 layouts) or the
    names of lerobot's LIBERO datasets."""
    cfg_path = Path(model) / "config.json"
    feats = json.loads(cfg_path.read_text()).get("input_features") or {} if cfg_path.is_file() else {}
    cams = {k.removeprefix("observation.images.") for k in feats if k.startswith("observation.images.")}
    if not cams or {"base_0_rgb", "left_wrist_0_rgb"} <= cams:
        return CAMERA_MAP
    if {"image", "wrist_image"} <= cams:
        return LEROBOT_DATASET_MAP
    raise SystemExit(f"libero harness: {model}: cameras {sorted(cams)}; which is the agent view and which the "
                     f"wrist? pass --serve-arg=--camera-map --serve-arg=observation/image=CAMERA (and the wrist's)")
CONTROL_HZ = 20  # LIBERO's control frequency (robosuite control_freq)


def task_key(suite: str, task: int) -> str:
    return f"{suite}:{task}"


def model_sized(request: dict, size) -> dict:
    """`request` with both 224-px frames letterboxed once more, to the server's `image_resolution`,
    by openpi-client's resize_with_pad: what collect.py stored for training. (Served a 224-px frame,
    a lerobot π0.5 checkpoint resizes it itself, with lerobot's torch resize, which is not PIL's.)"""
    from openpi_client import image_tools

    out = dict(request)
    for k in ("observation/image", "observation/wrist_image"):
        out[k] = image_tools.resize_with_pad(request[k], size[0], size[1])
    return out


def run_episode(policy, env: lenv.LiberoEnv, state: int, max_steps: int, latency: int = 0,
                client_resize: bool = False) -> dict:
    """One episode on initial state `state` (see the module doc)."""
    size = policy.get_server_metadata()["image_resolution"] if client_resize else None
    dt = 1.0 / CONTROL_HZ
    env.reset(state)
    obs, *_ = env.settle(render_last=True)
    # where the objects start (after settling): how far this episode is from the training demos
    start = {k.removesuffix("_pos"): [round(float(x), 5) for x in obs[k][:2]]
             for k in ("akita_black_bowl_1_pos", "plate_1_pos") if k in obs}
    plan = collections.deque()
    horizons, rtt, infer_ms, reach = [], [], [], []
    vel, jerk = [], []
    q_prev, v_prev = np.asarray(obs["robot0_joint_pos"], np.float64), None
    steps = stall = 0
    success = False
    gripper = -1.0
    error = None

    def tick(action, render):
        nonlocal obs, steps, success, q_prev, v_prev
        obs, _, done, _ = env.step(action, render=render)
        steps += 1
        success = success or bool(done)
        q = np.asarray(obs["robot0_joint_pos"], np.float64)
        v = (q - q_prev) / dt
        vel.append(float(np.linalg.norm(v)))
        if v_prev is not None:
            jerk.append(float(np.linalg.norm(v - v_prev) / dt))
        q_prev, v_prev = q, v
        return success or steps >= max_steps

    try:
        while steps < max_steps and not success:
            request = lenv.observation(obs, env.prompt)
            if size is not None:
                request = model_sized(request, size)
            reach.append(float(np.linalg.norm(obs["robot0_eef_pos"] - obs["akita_black_bowl_1_pos"]))
                         if "akita_black_bowl_1_pos" in obs else None)
            actions, h = ask(policy, request, rtt, infer_ms)
            horizons.append(h)
            plan.extend(actions[:h])
            ended = False
            for _ in range(latency):
                stall += 1
                # held ticks render nothing: the next observation is the one after the chunk's last action
                if ended := tick([0.0] * 6 + [gripper], render=False):
                    break
            while plan and not ended:
                a = plan.popleft()
                gripper = float(np.clip(a[6], -1, 1))
                ended = tick(a.tolist(), render=not plan and steps + 1 < max_steps)
            if ended:
                break
    except Exception as e:  # noqa: BLE001 - as openpi's example: the episode fails, the run goes on
        error = f"{type(e).__name__}: {e}"
    return {
        "seed": state, "initial_state": state, "success": success, "steps": steps, "chunks": len(horizons),
        "horizons": horizons, "rtt_ms_mean": float(np.mean(rtt)) if rtt else 0.0,
        "infer_ms_mean": float(np.mean(infer_ms)) if infer_ms else None,
        "vel_mean": float(np.mean(vel)) if vel else 0.0, "jerk_mean": float(np.mean(jerk)) if jerk else 0.0,
        "stall_ticks": stall, "hand_object_m": [r for r in reach if r is not None], "error": error,
        "start_xy": start,
    }


def run_suite(args) -> dict:
    from openpi_client import websocket_client_policy

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = json.loads((Path(args.model) / "config.json").read_text())
    p = int(cfg["chunk_size"])
    tasks = parse_range(args.tasks)
    states = parse_range(args.states)
    keys = [task_key(args.suite, t) for t in tasks]
    strategies = args.strategies or default_strategies(p)
    max_steps = args.max_steps or lenv.MAX_STEPS[args.suite]
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if (args.resume and results_path.exists()) else {}
    for name, value in (("latency_ticks", args.latency), ("max_steps", max_steps), ("model", str(args.model)),
                        ("client_resize", args.client_resize)):
        if results.get("meta", {}).get(name, value) != value:
            sys.exit(f"libero harness: --resume with {name}={value}, but {results_path} was run with "
                     f"{results['meta'][name]}; use another --out")
    done_states = results.get("meta", {}).get("states", [])
    if states[:len(done_states)] != done_states:  # a longer list extends the cells, another is refused
        sys.exit(f"libero harness: --resume with --states {args.states}, but {results_path} ran states "
                 f"{done_states}: a resumed run may only add states after them")
    results.setdefault("meta", {})
    results["meta"].update({
        "model": str(args.model), "chunk": p, "suite": args.suite, "tasks": keys,
        "strategies": list(dict.fromkeys(results["meta"].get("strategies", []) + strategies)),
        "episodes": len(states), "states": states,
        "eval_seed_base": None,
        "held_out": f"{args.suite} fixed initial states {args.states} of each task, in order (episode k = "
                    f"openpi's episode k, fixtures included)",
        "max_steps": max_steps, "server_seed": args.server_seed, "vla": args.vla, "render": lenv.RESOLUTION,
        "latency_ticks": args.latency, "client_resize": args.client_resize, "probe": False, "async_delay": None, "control_period_ms": 1e3 / CONTROL_HZ,
        "machine": machine(), "commit": commit(), "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "vla_binary": binary_info(args.vla), "command": " ".join(sys.argv),
    })
    cells = results.setdefault("cells", {})
    cmap = [] if any(a == "--camera-map" for a in args.serve_arg) else camera_map_for(args.model)
    results["meta"]["camera_map"] = cmap + args.serve_arg
    t_all = time.time()
    envs = {}
    for strat in strategies:
        todo = [t for t in tasks if len(cells.get(f"{task_key(args.suite, t)}|{strat}", {}).get("episodes_data", []))
                < len(states)]
        if not todo:
            continue
        server = Server(args.vla, args.model, strat, args.server_seed,
                        out / f"serve_{re.sub('[^A-Za-z0-9.]+', '_', strat)}.log", cmap + args.serve_arg)
        try:
            policy = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=server.port)
            for task in todo:
                key = f"{task_key(args.suite, task)}|{strat}"
                cell = cells.setdefault(key, {"task": task_key(args.suite, task), "strategy": strat,
                                              "episodes_data": []})
                # a fresh env per cell: episodes in order from state 0, as openpi runs them
                if task in envs:
                    envs.pop(task).close()
                envs[task] = lenv.LiberoEnv(args.suite, task)
                t0 = time.time()
                while len(cell["episodes_data"]) < len(states):
                    s = states[len(cell["episodes_data"])]
                    cell["episodes_data"].append(run_episode(policy, envs[task], s, max_steps, args.latency,
                                                             args.client_resize))
                    results_path.write_text(json.dumps(results, indent=1) + "\n")
                close_cell(cell, f"{key:40s}", t0, results, results_path)
        finally:
            server.stop()
    results["meta"]["wall_s_last_run"] = round(time.time() - t_all, 1)
    results_path.write_text(json.dumps(results, indent=1) + "\n")
    for e in envs.values():
        e.close()
    return results


def merge(out: Path, dirs: list[str]) -> dict:
    """One results.json from runs of the same checkpoint and protocol made in parallel (each
    process its own --out, its own strategies): the cells' union; meta from the first, with
    every run's command kept."""
    runs = [json.loads((Path(d) / "results.json").read_text()) for d in dirs]
    first = runs[0]["meta"]
    for d, r in zip(dirs, runs):
        for name in ("model", "suite", "states", "max_steps", "latency_ticks", "server_seed", "client_resize"):
            if r["meta"].get(name) != first.get(name):
                sys.exit(f"libero harness --merge: {d} has {name}={r['meta'].get(name)}, the first run "
                         f"{first.get(name)}")
    cells, strategies, tasks = {}, [], []
    for d, r in zip(dirs, runs):
        for key, cell in r["cells"].items():
            if key in cells:
                sys.exit(f"libero harness --merge: cell {key} is in two runs ({d})")
            cells[key] = cell
        strategies += [x for x in r["meta"]["strategies"] if x not in strategies]
        tasks += [t for t in r["meta"]["tasks"] if t not in tasks]
    meta = dict(first, strategies=strategies, tasks=tasks, command=" ; ".join(r["meta"]["command"] for r in runs),
                merged_from=[str(d) for d in dirs])
    out.mkdir(parents=True, exist_ok=True)
    merged = {"meta": meta, "cells": cells}
    (out / "results.json").write_text(json.dumps(merged, indent=1) + "\n")
    return merged


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--merge", nargs="+", metavar="DIR",
                    help="instead of running: merge these runs' results.json into --out and write its report")
    ap.add_argument("--model")
    ap.add_argument("--suite", default="libero_spatial", choices=sorted(lenv.MAX_STEPS))
    ap.add_argument("--tasks", default="0", help="task ids, e.g. 0-9 or 0,1,2,3,5,7,8")
    ap.add_argument("--states", default="0-4", help="initial states (episodes), in order, e.g. 0-4")
    ap.add_argument("--strategies", nargs="*", default=None,
                    help="default: static 1,2,4..p, random, action-trigger, uncertainty, autohorizon")
    ap.add_argument("--max-steps", type=int, default=None, help="default: the suite's (220/280/300/520/400)")
    ap.add_argument("--latency", type=int, default=0, metavar="TICKS",
                    help="control ticks the arm holds while each chunk is computed (counted in the step limit)")
    ap.add_argument("--client-resize", action="store_true",
                    help="send the frames letterboxed to the model's resolution (how the policies trained here "
                         "saw them) instead of openpi's 224 px")
    ap.add_argument("--server-seed", type=int, default=0)
    ap.add_argument("--serve-arg", action="append", default=[],
                    help="extra vla serve argument, repeatable (e.g. --serve-arg=--asset-id "
                         "--serve-arg=physical-intelligence/libero for openpi's conversion)")
    ap.add_argument("--vla", default=os.environ.get("VLA", "/work/bin/vla"))
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true", help="keep the episodes already in OUT/results.json")
    args = ap.parse_args()
    if args.merge:
        merge(Path(args.out), args.merge)
    elif not args.model:
        ap.error("--model is required (unless --merge)")
    else:
        run_suite(args)
    import report

    report.write_report(Path(args.out))


if __name__ == "__main__":
    main()
