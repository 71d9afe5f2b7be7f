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

Exit status 0 and a one-line `drive_server: OK ...` summary on success,
1 and `drive_server: FAIL ...` on any failure.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import urllib.request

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


def load_expected(path: str) -> list[np.ndarray]:
    with open(path) as f:
        data = json.load(f)
    chunks = data["chunks"] if isinstance(data, dict) else [data]
    return [np.asarray(c, dtype=np.float64) for c in chunks]


def check_healthz(host: str, port: int) -> None:
    url = f"http://{host}:{port}/healthz"
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            body = r.read().decode()
            check(r.status == 200 and body.strip() == "OK", f"/healthz answered {r.status} {body!r}")
    except OSError as e:
        raise Failure(f"/healthz: {e}") from e


def check_error_surfacing(host: str, port: int, features: dict) -> None:
    """A request that does not fit must raise RuntimeError with a one-line reason."""
    bad = websocket_client_policy.WebsocketClientPolicy(host=host, port=port)
    name = next((n for n, s in features.items() if s.get("dtype") != "str"), None)
    check(name is not None, "metadata lists no array input to break")
    obs = make_obs(features, 0, 0, "x", None)
    del obs[name]
    try:
        bad.infer(obs)
    except RuntimeError as e:
        reason = str(e).split("\n", 1)[-1]
        check("missing observation key" in reason and name in reason, f"unexpected error reason: {reason!r}")
        check("\n" not in reason.strip(), f"reason is not one line: {reason!r}")
    else:
        raise Failure(f"server accepted an observation without {name!r}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--steps", type=int, default=30, help="actions to execute")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--prompt", default="pick up the red cup")
    ap.add_argument("--obs-npz", help="use these arrays as the observation (every query)")
    ap.add_argument("--expect-actions", help="JSON: a chunk (list of lists) or {'chunks': [...]} for queries 0..k")
    ap.add_argument("--atol", type=float, default=1e-4, help="max abs diff for --expect-actions")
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

        chunks = [r["actions"] for r in broker.replies]
        max_diff = None
        if args.expect_actions:
            expected = load_expected(args.expect_actions)
            check(len(expected) <= len(chunks), f"expected {len(expected)} chunks, got only {len(chunks)}")
            max_diff = 0.0
            for i, want in enumerate(expected):
                check(want.shape == chunks[i].shape, f"chunk {i}: expected shape {want.shape}, got {chunks[i].shape}")
                d = float(np.max(np.abs(chunks[i].astype(np.float64) - want)))
                max_diff = max(max_diff, d)
                check(d <= args.atol, f"chunk {i}: max abs diff {d:.3g} > atol {args.atol:g}")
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
            summary += f", max|diff| {max_diff:.3g} (atol {args.atol:g})"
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
