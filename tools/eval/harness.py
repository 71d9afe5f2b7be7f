"""Closed-loop evaluation of `vla serve` on Meta-World through the real openpi client.

For every strategy a `vla serve --model M --strategy S --seed SEED --port 0` is started, an
unchanged `openpi_client.websocket_client_policy.WebsocketClientPolicy` connects to it, and
for every task and episode the simulator is run with positions drawn from a held-out seed
(EVAL_SEED_BASE + episode: training demos use seeds from 0; the same seeds for every
strategy, so cells are paired). The client renders a frame only when it asks for a new chunk,
resizes it as openpi clients do (`openpi_client.image_tools.resize_with_pad` to the server's
`image_resolution`, the PIL resize the training frames had), sends {frame, state, prompt},
executes the reply's first
`execution_horizon` actions, and stops at `info["success"]` or --max-steps.

Recorded per episode: success, steps, chunks requested, horizons chosen, client round-trip
and server inference time (ms), the hand-to-object distance at each request (free motion vs
contact), and joint-velocity smoothness of the Sawyer's 7 arm joints (velocity v_t = Δq/dt per env step; `vel_mean` = mean ‖v_t‖, `jerk_mean` = mean ‖v_t − v_{t−1}‖/dt,
lower is smoother).

Three protocols beyond the default (instant inference):
* `--latency D` (synchronous client, the way openpi's runtime drives a robot): every chunk
  request costs D control ticks during which the simulator advances with the arm holding still
  (zero hand displacement, the last gripper command); those ticks count against --max-steps,
  which is then a wall-clock budget. Small horizons pay D ticks per replan, as a real robot
  stalls while the policy computes.
* `--async-delay D` (asynchronous client, the engine's `autohorizon::AsyncRunner` and lerobot's
  async inference): the arm keeps executing the current chunk while the next is computed; the
  reply is merged ceil(round trip / 12.5 ms) + D ticks after its request. Cells are
  `SERVER_STRATEGY+OVERLAP/TRIGGER` (`static:16+weighted_average/threshold:0.5`,
  `autohorizon+rtc/horizon-da`); `async_protocol.run_episode_async` has the rules, tools/eval/README.md the
  differences from the runner, docs/real-time.md the measurements.
* `--probe`: execute every chunk whole, whatever the strategy said, and record for each action
  index how far the executed action is from Meta-World's scripted expert at the state it was
  executed in. With `--strategies autohorizon` this tests the paper's premise directly: does the
  horizon the attention picked mark where the chunk stops being trustworthy?

A strategy may carry an attention intervention for its server, `STRATEGY@INTERVENTION`
(`autohorizon@mask-lang`, `static:8@var-l:0.5`: `vla serve --intervention`).

  python tools/eval/harness.py --model weights/mw-push-v3-s4 --tasks push-v3 --episodes 50 --out results/
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mwenv  # noqa: E402
from async_protocol import run_episode_async  # noqa: E402

EVAL_SEED_BASE = 100_000


def default_strategies(p: int) -> list[str]:
    es, e = [], 1
    while e < p:
        es.append(e)
        e *= 2
    es.append(p)
    return [f"static:{e}" for e in es] + ["random:7", "action-trigger:0.1", "uncertainty:0.02:4", "autohorizon"]


class Server:
    """`vla serve` on a free port; stderr forwarded to a log file."""

    def __init__(self, vla: str, model: str, strategy: str, seed: int, log: Path, extra: list[str] | None = None):
        strategy, _, intervention = strategy.partition("+")[0].partition("@")
        cmd = [vla, "serve", "--model", model, "--strategy", strategy, "--seed", str(seed), "--port", "0"]
        if intervention:
            cmd += ["--intervention", intervention]
        if extra:  # e.g. the --rtc-* or --camera-map options
            cmd += extra
        self.log = open(log, "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.PIPE, text=True)
        self.port = None
        deadline = time.time() + 120
        lines = []
        while time.time() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                if self.proc.poll() is not None:
                    break
                continue
            lines.append(line)
            self.log.write(line)
            m = re.search(r"listening on ws://[^\s]*:(\d+)", line)
            if m:
                self.port = int(m.group(1))
                break
        if self.port is None:
            self.stop()
            raise RuntimeError(f"vla serve did not start: {' '.join(cmd)}\n{''.join(lines)}")
        self._drain = threading.Thread(target=self._pump, daemon=True)
        self._drain.start()

    def _pump(self):
        for line in self.proc.stderr:
            self.log.write(line)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.flush()


def ask(policy, request: dict, rtt: list, infer_ms: list):
    """One request: (actions as float64, the reply's execution horizon); the client's round
    trip and the server's infer_ms (ms) appended to the two lists."""
    t = time.perf_counter()
    reply = policy.infer(request)
    rtt.append((time.perf_counter() - t) * 1e3)
    timing = reply.get("policy_timing") or {}
    if "infer_ms" in timing:
        infer_ms.append(float(timing["infer_ms"]))
    return np.asarray(reply["actions"], dtype=np.float64), int(reply["execution_horizon"])


def run_episode(policy, env: mwenv.Env, seed: int, max_steps: int, latency: int = 0, probe: bool = False) -> dict:
    from openpi_client import image_tools

    size = policy.get_server_metadata()["image_resolution"]
    env.env.seed(seed)
    obs = env.reset()
    expert = mwenv.expert(env.task) if probe else None
    dt = float(env.env.dt)
    q_prev = env.qpos_arm()
    v_prev = None
    vel, jerk = [], []
    horizons, rtt, infer_ms, probes = [], [], [], []
    reach = []  # hand-to-object distance (m) at each chunk request: free motion vs contact
    steps, stall, success = 0, 0, False
    gripper = -1.0  # Meta-World starts with the gripper open
    done = False

    def tick(a):
        nonlocal obs, success, done, steps, q_prev, v_prev
        obs, _r, success, done, _info = env.step(a)
        steps += 1
        q = env.qpos_arm()
        v = (q - q_prev) / dt
        vel.append(float(np.linalg.norm(v)))
        if v_prev is not None:
            jerk.append(float(np.linalg.norm(v - v_prev) / dt))
        q_prev, v_prev = q, v
        return success or done or steps >= max_steps

    while steps < max_steps and not success and not done:
        frame = image_tools.resize_with_pad(env.render(), size[0], size[1])
        request = mwenv.request(env, obs, frame)
        actions, h = ask(policy, request, rtt, infer_ms)
        horizons.append(h)
        reach.append(float(np.linalg.norm(obs[4:7] - obs[0:3])))
        ended = False
        for _ in range(latency):
            stall += 1
            if ended := tick(np.array([0.0, 0.0, 0.0, gripper])):
                break
        if ended:
            if probe:
                probes.append({"h": h, "err": []})
            break
        errors = []
        for a in actions if probe else actions[:h]:
            if probe:
                errors.append(float(np.linalg.norm(np.clip(a[:4], -1, 1) - np.clip(expert.get_action(obs), -1, 1))))
            gripper = float(np.clip(a[3], -1, 1))
            if tick(a):
                break
        if probe:
            probes.append({"h": h, "err": errors})
    ep = {
        "seed": seed, "success": bool(success), "steps": steps, "chunks": len(horizons), "horizons": horizons,
        "rtt_ms_mean": float(np.mean(rtt)), "infer_ms_mean": float(np.mean(infer_ms)) if infer_ms else None,
        "vel_mean": float(np.mean(vel)) if vel else 0.0, "jerk_mean": float(np.mean(jerk)) if jerk else 0.0,
        "stall_ticks": stall, "hand_object_m": reach,
    }
    if probe:
        ep["probe"] = probes
    return ep


def machine() -> dict:
    """CPU model, family/model and the SIMD flags that matter for the engine (lscpu)."""
    info = {}
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return info
    for line in text.splitlines():
        k, _, v = line.partition(":")
        if k.strip() in ("Model name", "CPU family", "Model", "CPU(s)"):
            info[k.strip()] = v.strip()
        if k.strip() == "Flags":
            flags = v.split()
            info["simd"] = [f for f in flags if f.startswith(("avx512", "amx")) or f in ("avx2", "fma")]
    return info


def binary_info(path: str) -> dict:
    """The served binary's build time and hash: the checkout's HEAD need not be what it was built from."""
    import hashlib

    try:
        data = Path(path).read_bytes()
        mtime = time.strftime("%Y-%m-%d %H:%M", time.gmtime(Path(path).stat().st_mtime))
        return {"mtime_utc": mtime, "sha256": hashlib.sha256(data).hexdigest()[:16]}
    except OSError:
        return {}


def commit() -> str | None:
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def summarize(episodes: list[dict]) -> dict:
    s = np.array([e["success"] for e in episodes], dtype=float)
    n = len(s)
    hs = [h for e in episodes for h in e["horizons"]]
    succ_steps = [e["steps"] for e in episodes if e["success"]]
    out = {
        "episodes": n,
        "successes": int(s.sum()),
        "success_rate": float(s.mean()) if n else 0.0,
        "success_se": float(np.sqrt(s.mean() * (1 - s.mean()) / n)) if n else 0.0,
        "steps_mean": float(np.mean([e["steps"] for e in episodes])),
        "steps_to_success_mean": float(np.mean(succ_steps)) if succ_steps else None,
        "chunks_mean": float(np.mean([e["chunks"] for e in episodes])),
        "horizon_mean": float(np.mean(hs)) if hs else None,
        "horizon_median": float(np.median(hs)) if hs else None,
        "rtt_ms_mean": float(np.mean([e["rtt_ms_mean"] for e in episodes])),
        "infer_ms_mean": float(np.mean([e["infer_ms_mean"] for e in episodes if e["infer_ms_mean"] is not None]))
        if any(e["infer_ms_mean"] is not None for e in episodes) else None,
        "vel_mean": float(np.mean([e["vel_mean"] for e in episodes])),
        "jerk_mean": float(np.mean([e["jerk_mean"] for e in episodes])),
        "stall_ticks_mean": float(np.mean([e.get("stall_ticks", 0) for e in episodes])),
    }
    if any("async_chunks" in e for e in episodes):
        ch = [c for e in episodes for c in e.get("async_chunks", []) if not c["warm_start"]]
        jumps = [c["velocity_jump"] for c in ch if c["velocity_jump"] is not None]
        out.update({
            "late_ticks_mean": float(np.mean([e["late_ticks"] for e in episodes])),
            "late_chunk_frac": float(np.mean([c["late_ticks"] > 0 for c in ch])) if ch else 0.0,
            "velocity_jump_mean": float(np.mean(jumps)) if jumps else None,
            "velocity_jump_p90": float(np.percentile(jumps, 90)) if jumps else None,
            "delay_mean": float(np.mean([c["delay"] for c in ch])) if ch else None,
            "delay_max": int(max(c["delay"] for c in ch)) if ch else None,
            "wall_ticks_mean": float(np.mean([c["wall_ticks"] for c in ch])) if ch else None,
            "stale_mean": float(np.mean([c["stale"] for c in ch])) if ch else None,
            "executed_per_chunk_mean": float(np.mean([c["executed"] for c in ch])) if ch else None,
        })
    return out


def close_cell(cell: dict, label: str, t0: float, results: dict, results_path: Path):
    """A finished cell: its summary and wall time, one progress line, results.json rewritten."""
    cell["summary"] = summarize(cell["episodes_data"])
    cell["wall_s"] = round(time.time() - t0, 1)
    sm = cell["summary"]
    print(f"{label} success {sm['successes']}/{sm['episodes']} "
          f"horizon {sm['horizon_mean'] or 0:.2f} steps {sm['steps_mean']:.1f} chunks {sm['chunks_mean']:.1f} "
          f"infer {sm['infer_ms_mean'] or 0:.1f} ms"
          + (f" late {sm['late_ticks_mean']:.1f} jump {sm['velocity_jump_mean'] or 0:.3f}"
             if "late_ticks_mean" in sm else "") + f"  ({cell['wall_s']:.0f}s)", flush=True)
    results_path.write_text(json.dumps(results, indent=1) + "\n")


def run_suite(args) -> dict:
    from openpi_client import websocket_client_policy

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = json.loads((Path(args.model) / "config.json").read_text())
    p = int(cfg["chunk_size"])
    mwenv.STATE_FEATURES[0] = cfg["input_features"]["observation.state"]["shape"][0] == len(mwenv.FEATURE_NAMES)
    strategies = args.strategies or default_strategies(p)
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if (args.resume and results_path.exists()) else {}
    if args.async_delay is not None and (args.latency or args.probe):
        sys.exit("harness: --async-delay is a protocol of its own (not with --latency or --probe)")
    if args.async_delay is None and any("+" in s for s in strategies):
        sys.exit("harness: STRATEGY+OVERLAP/TRIGGER cells need --async-delay D")
    for name, value in (("latency_ticks", args.latency), ("probe", args.probe), ("max_steps", args.max_steps),
                        ("async_delay", args.async_delay)):
        if results.get("meta", {}).get(name, value) != value:
            sys.exit(f"harness: --resume with {name}={value}, but {results_path} was run with "
                     f"{results['meta'][name]}; use another --out")
    results.setdefault("meta", {})
    results["meta"].update({
        "model": str(args.model), "chunk": p, "tasks": args.tasks,
        # --resume with fewer strategies keeps the cells (and the report rows) of the others
        "strategies": list(dict.fromkeys(results.get("meta", {}).get("strategies", []) + strategies)),
        "episodes": args.episodes, "eval_seed_base": args.seed_base, "max_steps": args.max_steps,
        "server_seed": args.server_seed, "vla": args.vla, "render": args.render,
        "latency_ticks": args.latency, "probe": args.probe, "async_delay": args.async_delay,
        "async_wall_ticks": args.async_wall_ticks,
        "control_period_ms": 12.5,
        "rtc": {"horizon": args.rtc_horizon, "schedule": args.rtc_schedule, "max_guidance": args.rtc_max_guidance},
        "machine": machine(), "commit": commit(), "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "vla_binary": binary_info(args.vla),
        "command": " ".join(sys.argv),
    })
    cells = results.setdefault("cells", {})
    envs = {t: mwenv.Env(t, seed=args.seed_base, size=args.render, max_steps=args.max_steps) for t in args.tasks}
    t_all = time.time()
    for strat in strategies:
        todo = [t for t in args.tasks if len(cells.get(f"{t}|{strat}", {}).get("episodes_data", [])) < args.episodes]
        if not todo:
            continue
        rtc = None
        if "+rtc" in strat:
            rtc = ["--rtc-horizon", str(args.rtc_horizon), "--rtc-schedule", args.rtc_schedule,
                   "--rtc-max-guidance", str(args.rtc_max_guidance)]
        server = Server(args.vla, args.model, strat, args.server_seed,
                        out / f"serve_{re.sub('[^A-Za-z0-9.]+', '_', strat)}.log", rtc)
        try:
            policy = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=server.port)
            for task in todo:
                key = f"{task}|{strat}"
                cell = cells.setdefault(key, {"task": task, "strategy": strat, "episodes_data": []})
                t0 = time.time()
                while len(cell["episodes_data"]) < args.episodes:
                    ep = len(cell["episodes_data"])
                    if "+" in strat:
                        cell["episodes_data"].append(run_episode_async(policy, envs[task], args.seed_base + ep,
                                                                       args.max_steps, strat, args.async_delay,
                                                                       wall_ticks_fixed=args.async_wall_ticks))
                    else:
                        cell["episodes_data"].append(run_episode(policy, envs[task], args.seed_base + ep,
                                                                 args.max_steps, args.latency, args.probe))
                close_cell(cell, f"{task:24s} {strat:22s}", t0, results, results_path)
        finally:
            server.stop()
    results["meta"]["wall_s_last_run"] = round(time.time() - t_all, 1)
    results_path.write_text(json.dumps(results, indent=1) + "\n")
    for e in envs.values():
        e.close()
    return results


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--tasks", nargs="+", default=["push-v3"])
    ap.add_argument("--strategies", nargs="*", default=None, help="default: static 1,2,4..p, random, action-trigger, uncertainty, autohorizon")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--max-steps", type=int, default=200)
    ap.add_argument("--seed-base", type=int, default=EVAL_SEED_BASE)
    ap.add_argument("--server-seed", type=int, default=0)
    ap.add_argument("--latency", type=int, default=0, metavar="TICKS",
                    help="control ticks the arm holds still while each chunk is computed (counted in --max-steps)")
    ap.add_argument("--probe", action="store_true",
                    help="execute every chunk whole and record each action's distance to the scripted expert")
    ap.add_argument("--async-delay", type=int, default=None, metavar="D",
                    help="asynchronous protocol: the arm keeps executing while a chunk is computed; a reply "
                         "arrives ceil(round trip / 12.5 ms) + D ticks after its request (cells "
                         "STRATEGY+OVERLAP/TRIGGER, e.g. static:16+latest_only/threshold:0.5, autohorizon+rtc/horizon)")
    ap.add_argument("--async-wall-ticks", type=int, default=None, metavar="W",
                    help="take the wall part of every delay as W ticks instead of the measured round trip "
                         "(reproducible runs; the tables in docs/real-time.md use the measured one)")
    ap.add_argument("--rtc-horizon", type=int, default=10, help="vla serve --rtc-horizon for +rtc cells (lerobot: 10)")
    ap.add_argument("--rtc-schedule", default="linear", help="vla serve --rtc-schedule for +rtc cells")
    ap.add_argument("--rtc-max-guidance", type=float, default=10.0, help="vla serve --rtc-max-guidance for +rtc cells")
    ap.add_argument("--render", type=int, default=64, help="camera frame size sent to the server")
    ap.add_argument("--vla", default=os.environ.get("VLA", "/work/bin/vla"))
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true", help="keep the cells already in OUT/results.json")
    args = ap.parse_args()
    run_suite(args)
    import report

    report.write_report(Path(args.out))


if __name__ == "__main__":
    main()
