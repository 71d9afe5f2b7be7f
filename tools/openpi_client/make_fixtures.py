#!/usr/bin/env python3
"""Write msgpack fixtures packed by the REAL openpi_client.msgpack_numpy.

The Rust codec tests in crates/server/tests/codec_fixtures.rs decode these bytes
and (for the ones marked "roundtrip") re-encode them byte-for-byte.

    tools/openpi_client/setup.sh
    /work/venv/openpi/bin/python tools/openpi_client/make_fixtures.py crates/server/tests/fixtures
"""
import pathlib
import sys

import numpy as np
from openpi_client import msgpack_numpy


def main() -> None:
    out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "crates/server/tests/fixtures")
    out.mkdir(parents=True, exist_ok=True)

    # 1. An openpi/LIBERO-style observation, exactly as a robot client sends it.
    img = (np.arange(4 * 5 * 3) % 256).astype(np.uint8).reshape(4, 5, 3)
    wrist = (np.arange(3 * 4 * 5) % 256).astype(np.uint8).reshape(3, 4, 5)  # CHW
    state = np.linspace(-1.0, 1.0, 8, dtype=np.float32)
    obs = {
        "observation/image": img,
        "observation/wrist_image": wrist,
        "observation/state": state,
        "prompt": "pick up the red cup",
    }
    (out / "obs_libero.msgpack").write_bytes(msgpack_numpy.packb(obs))

    # 2. Every dtype the client can produce, plus scalars and plain msgpack values.
    arrays = {
        "b1": np.array([True, False, True]),
        "u1": np.array([0, 1, 255], dtype=np.uint8),
        "i1": np.array([-128, 0, 127], dtype=np.int8),
        "u2": np.array([0, 65535], dtype=np.uint16),
        "i2": np.array([-2, 3], dtype=np.int16),
        "u4": np.array([7], dtype=np.uint32),
        "i4": np.array([[1, -2], [3, -4]], dtype=np.int32),
        "u8": np.array([2**63], dtype=np.uint64),
        "i8": np.array([-(2**40)], dtype=np.int64),
        "f2": np.array([0.5, -2.0], dtype=np.float16),
        "f4": np.array([1.5, -0.25, 3.0], dtype=np.float32),
        "f8": np.array([np.pi], dtype=np.float64),
        "f4_be": np.array([1.5, -0.25], dtype=">f4"),
        "f4_0d": np.array(2.5, dtype=np.float32),
        "empty": np.zeros((0, 3), dtype=np.float32),
        "unicode": np.array("héllo"),
        "np_f32": np.float32(1.25),
        "np_i64": np.int64(-7),
        "np_bool": np.bool_(True),
        "np_str": np.str_("hi"),
        "nested": {"a": {"b": np.array([1, 2], dtype=np.int16)}, "list": [1, -1, 300, 2.5, None, True, b"\x00\x01", "s"]},
    }
    (out / "dtypes.msgpack").write_bytes(msgpack_numpy.packb(arrays))

    # 3. A reply as openpi's WebsocketPolicyServer sends it (roundtrip reference).
    reply = {
        "actions": (np.arange(10 * 7, dtype=np.float32) / 100.0).reshape(10, 7),
        "policy_timing": {"infer_ms": 12.5},
        "server_timing": {"infer_ms": 13.25, "prev_total_ms": 20.0},
    }
    (out / "reply_openpi.msgpack").write_bytes(msgpack_numpy.packb(reply))

    # 4. A truncated message and garbage, for decode errors.
    whole = msgpack_numpy.packb(obs)
    (out / "truncated.msgpack").write_bytes(whole[: len(whole) // 2])

    for p in sorted(out.glob("*.msgpack")):
        print(f"{p}: {p.stat().st_size} bytes")


if __name__ == "__main__":
    main()
