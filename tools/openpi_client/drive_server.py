#!/usr/bin/env python3
"""Drive a policy server with the REAL openpi client (PyPI `openpi-client`).

Works against `vla serve`, the `fake_server` example, or openpi's own
`scripts/serve_policy.py` (useful to record reference actions with
--dump-actions and replay them against the Rust server with --expect-actions).

    py=$(tools/openpi_client/setup.sh)
    cargo run -p vla-server --example fake_server -- --port 8000 &
    $py tools/openpi_client/drive_server.py --port 8000 --steps 30 --check-errors

Observations are synthesised from the server metadata's `input_features`
(uint8 images, float32 vectors, `str` prompt), deterministically from
(--seed, query index), or loaded from --obs-npz. A small broker executes
`execution_horizon` actions of each chunk before re-querying (openpi's
ActionChunkBroker uses a fixed horizon instead).

Against `vla serve` (see tools/openpi_client/ci_check.sh, which runs all of this):

    # the observation as files: obs.npz for this script, frame.png + state.txt for `vla infer`
    $py drive_server.py --port 8000 --write-obs /tmp/obs
    vla infer --model M --image /tmp/obs/frame.png --state "$(cat /tmp/obs/state.txt)" \
        --prompt "pick up the bowl" --seed 7 --json > /tmp/e7.json          # server started with --seed 7
    $py drive_server.py --port 8000 --obs-npz /tmp/obs/obs.npz --prompt "pick up the bowl" \
        --expect-actions /tmp/e7.json --atol 1e-6 --check-errors
    # concurrent clients; a reply per client re-computed by `vla infer --seed <noise_seed>`
    $py drive_server.py --port 8000 --load 4x10 --verify-cmd "vla infer --model M"

Exit status 0 and a one-line `drive_server: OK ...` summary on success,
1 and `drive_server: FAIL ...` on any failure.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import struct
import subprocess
import sys
import threading
import time
import urllib.request
import zlib

import numpy as np
from openpi_client import websocket_client_policy


class Failure(Exception):
    pass


def check(cond: bool, msg: str) -> None:
    if not cond:
        raise Failure(msg)


class ExecutionHorizonBroker:
    """Like openpi_client.action_chunk_broker.ActionChunkBroker, but executes the
    number of actions the server asks for (`execution_horizon` in each reply)."""

    def __init__(self, policy, validate):
        self._policy = policy
        self._validate = validate
        self._chunk = None
        self._step = 0
        self._horizon = 0
        self.replies: list[dict] = []
        self.latencies_ms: list[float] = []

    @property
    def num_queries(self) -> int:
        return len(self.replies)

    def infer(self, obs: dict) -> dict:
        if self._chunk is None or self._step >= self._horizon:
            t = time.perf_counter()
            reply = self._policy.infer(obs)
            self.latencies_ms.append((time.perf_counter() - t) * 1e3)
            self._validate(reply)
            self.replies.append(reply)
            self._chunk = reply
            self._step = 0
            self._horizon = int(reply["execution_horizon"])
        out = {k: (v[self._step] if isinstance(v, np.ndarray) else v) for k, v in self._chunk.items()}
        self._step += 1
        return out


def make_obs(features: dict, seed: int, query: int, prompt: str, npz) -> dict:
    if npz is not None:
        obs = {k: npz[k] for k in npz.files}
        obs.setdefault("prompt", prompt)
        return obs
    rng = np.random.default_rng([seed, query])
    obs = {}
    for name, spec in features.items():
        dtype = str(spec.get("dtype", "float32"))
        shape = tuple(int(d) for d in spec.get("shape", []))
        if dtype == "str":
            obs[name] = prompt
        elif dtype == "uint8":
            obs[name] = rng.integers(0, 256, size=shape, dtype=np.uint8)
        else:
            obs[name] = rng.uniform(-1.0, 1.0, size=shape).astype(dtype)
    return obs


def load_expected(paths: list[str]) -> list[tuple[np.ndarray, int | None]]:
    """Chunks (and horizons where known) for queries 0..k, from each file in order:
    a chunk (list of lists), {'chunks': [...]} (--dump-actions) or `vla infer --json` output."""
    out = []
    for path in paths:
        with open(path) as f:
            data = json.load(f)
        if isinstance(data, dict) and "chunks" in data:
            out += [(np.asarray(c, dtype=np.float64), None) for c in data["chunks"]]
        elif isinstance(data, dict) and "actions" in data:
            out.append((np.asarray(data["actions"], dtype=np.float64), data.get("horizon")))
        else:
            out.append((np.asarray(data, dtype=np.float64), None))
    return out


def write_png(path: str, rgb: np.ndarray) -> None:
    """Minimal lossless RGB8 PNG writer (no Pillow needed)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].astype(np.uint8).tobytes() for y in range(h))

    def chunk(tag: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def image_features(features: dict) -> list[str]:
    return [n for n, s in features.items() if str(s.get("dtype")) == "uint8" and len(s.get("shape", [])) == 3]


def write_obs(features: dict, seed: int, out_dir: str) -> dict:
    """The observation `make_obs` synthesises for query 0, as obs.npz (for --obs-npz), plus
    frame.png (first camera) and state.txt (comma-separated) for `vla infer`."""
    os.makedirs(out_dir, exist_ok=True)
    obs = make_obs(features, seed, 0, "", None)
    arrays = {k: v for k, v in obs.items() if isinstance(v, np.ndarray)}
    np.savez(os.path.join(out_dir, "obs.npz"), **arrays)
    cams = image_features(features)
    check(bool(cams), "metadata lists no uint8 HxWx3 camera")
    write_png(os.path.join(out_dir, "frame.png"), obs[cams[0]])
    state = next((v for k, v in arrays.items() if v.ndim == 1), None)
    if state is not None:
        with open(os.path.join(out_dir, "state.txt"), "w") as f:
            f.write(",".join(repr(float(x)) for x in state))
    return obs


def vla_infer(cmd: str, obs: dict, features: dict, prompt: str, seed: int, work: str) -> dict:
    """Run `<cmd> --image PNG --prompt P --state S --seed N --json` on `obs` (first camera)."""
    os.makedirs(work, exist_ok=True)
    png = os.path.join(work, f"frame-{seed}.png")
    write_png(png, obs[image_features(features)[0]])
    argv = shlex.split(cmd) + ["--image", png, "--prompt", prompt, "--seed", str(seed), "--json"]
    state = next((v for k, v in obs.items() if isinstance(v, np.ndarray) and v.ndim == 1), None)
    if state is not None:
        argv += ["--state", ",".join(repr(float(x)) for x in state)]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    check(r.returncode == 0, f"{' '.join(argv[:2])} failed: {' '.join(r.stderr.split())[-300:]}")
    return json.loads(r.stdout)


def load_test(args, features: dict, chunk: int, dim: int, validate) -> str:
    """N clients x M requests at once, each client with its own observation. Checks every
    request got exactly one well-formed reply, that noise seeds are all distinct (the server
    serialises inference), and — with --verify-cmd — that one reply per client equals
    `vla infer --seed <noise_seed>` on that client's observation (so no reply went to the
    wrong client)."""
    n, m = (int(x) for x in args.load.lower().split("x"))
    results: list[list] = [[] for _ in range(n)]
    errors: list[str] = []
    barrier = threading.Barrier(n)

    def client(i: int) -> None:
        try:
            pol = websocket_client_policy.WebsocketClientPolicy(host=args.host, port=args.port)
            obs = make_obs(features, args.seed + 1000 + i, 0, args.prompt, None)
            barrier.wait(timeout=60)
            for q in range(m):
                t = time.perf_counter()
                reply = pol.infer(obs)
                ms = (time.perf_counter() - t) * 1e3
                validate(reply)
                results[i].append((ms, reply.get("noise_seed"), reply["actions"], int(reply["execution_horizon"])))
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(f"client {i}: {type(e).__name__}: {' '.join(str(e).split())}")

    t0 = time.perf_counter()
    threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=600)
    wall = time.perf_counter() - t0
    check(not errors, "; ".join(errors))
    check(all(not t.is_alive() for t in threads), "a load client hung")
    counts = [len(r) for r in results]
    check(counts == [m] * n, f"replies per client {counts}, want {m} each (lost replies)")
    seeds = [s for r in results for (_, s, _, _) in r]
    if all(s is not None for s in seeds):
        check(len(set(seeds)) == n * m, f"noise seeds repeat across {n * m} replies: {sorted(seeds)}")
    verified = 0
    if args.verify_cmd:
        check(all(s is not None for s in seeds), "replies carry no noise_seed; cannot verify")
        for i in range(n):
            obs = make_obs(features, args.seed + 1000 + i, 0, args.prompt, None)
            _, s, got, h = results[i][-1]
            want = vla_infer(args.verify_cmd, obs, features, args.prompt, int(s), os.path.join(args.work_dir, f"client{i}"))
            d = float(np.max(np.abs(got.astype(np.float64) - np.asarray(want["actions"], dtype=np.float64))))
            check(d <= args.atol, f"client {i}: reply with noise_seed {s} differs from vla infer by {d:.3g} (mixed reply?)")
            check(want.get("horizon") in (None, h), f"client {i}: horizon {h} but vla infer says {want.get('horizon')}")
            verified += 1
    lat = np.array([ms for r in results for (ms, _, _, _) in r])
    p50, p90, p99 = np.percentile(lat, [50, 90, 99])
    return (
        f"load {n}x{m}: {n * m} replies in {wall:.2f} s ({n * m / wall:.1f} req/s), latency p50 {p50:.2f} ms "
        f"p90 {p90:.2f} ms p99 {p99:.2f} ms max {lat.max():.2f} ms, seeds distinct, {verified} replies re-computed"
    )


def check_healthz(host: str, port: int) -> None:
    url = f"http://{host}:{port}/healthz"
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            body = r.read().decode()
            check(r.status == 200 and body.strip() == "OK", f"/healthz answered {r.status} {body!r}")
    except OSError as e:
        raise Failure(f"/healthz: {e}") from e


def check_error_surfacing(host: str, port: int, features: dict) -> None:
    """A request that does not fit must raise RuntimeError with a one-line reason naming the key:
    a NaN in the first float vector (every server must refuse that; `vla serve` masks a missing
    camera, so deleting one is no error there), else a missing array input."""
    bad = websocket_client_policy.WebsocketClientPolicy(host=host, port=port)
    obs = make_obs(features, 0, 0, "x", None)
    vec = next((n for n, s in features.items() if str(s.get("dtype", "")).startswith("float")), None)
    if vec is not None:
        name, want = vec, "non-finite"
        obs[name] = np.full_like(obs[name], np.nan)
    else:
        name = next((n for n, s in features.items() if s.get("dtype") != "str"), None)
        check(name is not None, "metadata lists no array input to break")
        want = "missing observation key"
        del obs[name]
    try:
        bad.infer(obs)
    except RuntimeError as e:
        reason = str(e).split("\n", 1)[-1]
        check(want in reason and name in reason, f"unexpected error reason: {reason!r}")
        check("\n" not in reason.strip(), f"reason is not one line: {reason!r}")
    else:
        raise Failure(f"server accepted an observation with a broken {name!r}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--steps", type=int, default=30, help="actions to execute")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--prompt", default="pick up the red cup")
    ap.add_argument("--obs-npz", help="use these arrays as the observation (every query)")
    ap.add_argument(
        "--expect-actions",
        action="append",
        default=[],
        help="JSON for the next queries, in order: a chunk (list of lists), {'chunks': [...]} or `vla infer --json` "
        "output (its horizon is checked too); repeat for queries 1, 2, ...",
    )
    ap.add_argument("--atol", type=float, default=1e-4, help="max abs diff for --expect-actions / --verify-cmd")
    ap.add_argument("--write-obs", metavar="DIR", help="only write the synthesised observation (obs.npz, frame.png, state.txt) and exit")
    ap.add_argument("--load", metavar="NxM", help="instead of the broker run: N concurrent clients x M requests")
    ap.add_argument("--verify-cmd", help="with --load: e.g. 'vla infer --model M --tokenizer T', to re-compute one reply per client")
    ap.add_argument("--work-dir", default="/tmp/drive_server", help="scratch files for --verify-cmd")
    ap.add_argument("--dump-actions", help="write the received chunks as JSON ({'chunks': [...]})")
    ap.add_argument("--check-errors", action="store_true", help="also check that a bad request raises RuntimeError")
    ap.add_argument("--no-healthz", action="store_true", help="skip the GET /healthz check")
    args = ap.parse_args()

    try:
        if not args.no_healthz:
            check_healthz(args.host, args.port)
        policy = websocket_client_policy.WebsocketClientPolicy(host=args.host, port=args.port)
        meta = policy.get_server_metadata()
        check(isinstance(meta, dict), f"metadata is {type(meta).__name__}, not a map")
        for key in ("chunk_size", "action_dim", "execution_horizon"):
            check(isinstance(meta.get(key), int) and meta[key] > 0, f"metadata {key!r} missing or not a positive int: {meta.get(key)!r}")
        chunk, dim = meta["chunk_size"], meta["action_dim"]
        features = meta.get("input_features") or {}
        npz = np.load(args.obs_npz) if args.obs_npz else None
        check(bool(features) or npz is not None, "metadata has no input_features; pass --obs-npz")

        if args.write_obs:
            write_obs(features, args.seed, args.write_obs)
            print(f"drive_server: OK wrote observation to {args.write_obs}")
            return 0

        def validate(reply: dict) -> None:
            for key in ("actions", "server_timing", "execution_horizon", "policy_timing"):
                check(key in reply, f"reply lacks {key!r} (keys: {sorted(reply)})")
            a = reply["actions"]
            check(isinstance(a, np.ndarray), f"actions is {type(a).__name__}, not ndarray")
            check(a.dtype == np.float32, f"actions dtype {a.dtype}, want float32")
            check(a.shape == (chunk, dim), f"actions shape {a.shape}, want {(chunk, dim)}")
            check(bool(np.isfinite(a).all()), "actions contain non-finite values")
            h = reply["execution_horizon"]
            check(isinstance(h, int) and 1 <= h <= chunk, f"execution_horizon {h!r} not in 1..{chunk}")
            st = reply["server_timing"]
            check(isinstance(st, dict) and isinstance(st.get("infer_ms"), float), f"server_timing.infer_ms missing: {st!r}")
            check(isinstance(reply["policy_timing"], dict), "policy_timing is not a map")

        if args.load:
            print(f"drive_server: OK {load_test(args, features, chunk, dim, validate)}")
            return 0

        broker = ExecutionHorizonBroker(policy, validate)
        executed = []
        for _ in range(args.steps):
            obs = make_obs(features, args.seed, broker.num_queries, args.prompt, npz)
            step = broker.infer(obs)
            check(step["actions"].shape == (dim,), f"broker step has shape {step['actions'].shape}")
            executed.append(step["actions"])
        horizons = [r["execution_horizon"] for r in broker.replies]
        expected_queries = 0
        left = args.steps
        for h in horizons:
            if left <= 0:
                break
            expected_queries += 1
            left -= h
        check(expected_queries == broker.num_queries, f"{broker.num_queries} queries for {args.steps} steps with horizons {horizons}")
        check(all("prev_total_ms" in r["server_timing"] for r in broker.replies[1:]), "prev_total_ms missing after the first reply")
        # the broker executed exactly the first execution_horizon actions of each chunk, in order
        want_steps = np.concatenate([r["actions"][: r["execution_horizon"]] for r in broker.replies])[: args.steps]
        check(np.array_equal(np.stack(executed), want_steps), "executed actions are not each chunk's first execution_horizon rows")

        chunks = [r["actions"] for r in broker.replies]
        max_diff = None
        if args.expect_actions:
            expected = load_expected(args.expect_actions)
            check(len(expected) <= len(chunks), f"expected {len(expected)} chunks, got only {len(chunks)}")
            max_diff = 0.0
            for i, (want, want_h) in enumerate(expected):
                check(want.shape == chunks[i].shape, f"chunk {i}: expected shape {want.shape}, got {chunks[i].shape}")
                d = float(np.max(np.abs(chunks[i].astype(np.float64) - want)))
                max_diff = max(max_diff, d)
                check(d <= args.atol, f"chunk {i}: max abs diff {d:.3g} > atol {args.atol:g}")
                got_h = broker.replies[i]["execution_horizon"]
                check(want_h is None or want_h == got_h, f"chunk {i}: execution_horizon {got_h}, expected {want_h}")
        if args.dump_actions:
            with open(args.dump_actions, "w") as f:
                json.dump({"chunks": [c.tolist() for c in chunks], "seed": args.seed, "prompt": args.prompt}, f)
        if args.check_errors:
            check_error_surfacing(args.host, args.port, features)
            # the first connection must still be served after another client's error
            obs = make_obs(features, args.seed, 0, args.prompt, npz)
            validate(policy.infer(obs))

        lat = np.array(broker.latencies_ms)
        summary = (
            f"OK {args.steps} steps, {broker.num_queries} queries, chunk {chunk}x{dim}, horizon {horizons[0]}, "
            f"model {meta.get('model_name', '?')!s}, latency p50 {np.percentile(lat, 50):.2f} ms p99 {np.percentile(lat, 99):.2f} ms"
        )
        if max_diff is not None:
            summary += f", {len(expected)} chunk(s) match (max|diff| {max_diff:.3g}, atol {args.atol:g})"
        if args.check_errors:
            summary += ", error surfacing OK"
        print(f"drive_server: {summary}")
        return 0
    except Failure as e:
        print(f"drive_server: FAIL {e}")
        return 1
    except Exception as e:  # connection refused, client raised, ...
        print(f"drive_server: FAIL {type(e).__name__}: {' '.join(str(e).split())}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
