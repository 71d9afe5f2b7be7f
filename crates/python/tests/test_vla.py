"""The `vla` Python package against the `vla` command line it wraps.

Every equality here is exact (np.array_equal after np.isfinite), on the committed fixtures and
checkpoints; the CLI is the binary VLA_BIN names (default <repo>/target/release/vla), which
tools/python/ci_check.sh passes. Run: tools/python/ci_check.sh PATH/TO/vla.
"""

import json
import os
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

import vla

REPO = Path(__file__).resolve().parents[3]
FIXTURES = REPO / "tests" / "fixtures"
PUSH = REPO / "weights" / "mw-push-v3-s4"
DEMO = REPO / "weights" / "demo"
TEST_TOKENIZER = REPO / "crates" / "preprocess" / "tests" / "fixtures" / "tokenizer.json"
VLA_BIN = Path(os.environ.get("VLA_BIN", REPO / "target" / "release" / "vla"))

# The raw-input fixtures of every family: (checkpoint, inputs, extra CLI flags).
RAW_CASES = {
    "pi05-tiny_f32_1cam": ("tiny_f32_1cam/checkpoint", "tiny_f32_1cam/reference.safetensors", []),
    "pi05-tiny_bf16_3cam": ("tiny_bf16_3cam/checkpoint", "tiny_bf16_3cam/reference.safetensors", []),
    "pi05-tiny_f32_noprefix": ("tiny_f32_noprefix/checkpoint", "tiny_f32_noprefix/reference.safetensors", []),
    "pi05-tiny_f32_tied_lm_head": (
        "tiny_f32_tied_lm_head/checkpoint",
        "tiny_f32_tied_lm_head/reference.safetensors",
        [],
    ),
    "pi0-f32_1cam": ("pi0_f32_1cam/checkpoint", "pi0_f32_1cam/reference.safetensors", []),
    "pi0-bf16_2cam": ("pi0_bf16_2cam/checkpoint", "pi0_bf16_2cam/reference.safetensors", []),
    "pi0-f32_3cam_masked": ("pi0_f32_3cam_masked/checkpoint", "pi0_f32_3cam_masked/reference.safetensors", []),
    "groot-isaac": ("groot_tiny/isaac", "groot_tiny/reference.safetensors", ["eagle"]),
    "groot-lerobot": ("groot_tiny/lerobot", "groot_tiny/reference.safetensors", ["eagle"]),
}
FAMILY_OF_CASE = {"pi05": "π0.5", "pi0": "π0", "groot": "GR00T N1.5"}


# ---- helpers -------------------------------------------------------------------------------


def cli(*args):
    """`vla ARGS…`: (exit status, stdout, stderr)."""
    assert VLA_BIN.is_file(), f"{VLA_BIN}: build it (cargo build --release -p vla-cli) or set VLA_BIN"
    out = subprocess.run([str(VLA_BIN), *map(str, args)], capture_output=True, text=True, timeout=600)
    return out.returncode, out.stdout, out.stderr


def cli_json(*args):
    code, stdout, stderr = cli(*args, "--json")
    assert code == 0, stderr
    return json.loads(stdout)


def cli_error(*args):
    """The one-line message `vla` prints after `error: `."""
    code, _, stderr = cli(*args)
    assert code != 0
    lines = [line for line in stderr.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, stderr
    return lines[0][len("error: ") :]


def finite_equal(got, want):
    """Bit-for-bit equality of two float arrays, neither holding a NaN or an infinity."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, (got.shape, want.shape)
    assert np.isfinite(got).all() and np.isfinite(want).all()
    assert np.array_equal(got, want), f"max |diff| = {np.abs(got.astype(np.float64) - want).max()}"


def cli_actions(reply):
    return np.array(reply["actions"], dtype=np.float64).astype(np.float32)


def write_png(path, rgb):
    """An 8-bit RGB PNG of an (H, W, 3) uint8 array: the same pixels for `vla --image`."""
    height, width, _ = rgb.shape
    rows = b"".join(b"\x00" + rgb[y].tobytes() for y in range(height))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")
    Path(path).write_bytes(png)


SAFETENSORS_DTYPES = {"F32": np.float32, "F64": np.float64, "I64": np.int64, "I32": np.int32, "U8": np.uint8}


def read_safetensors(path):
    """(tensors by name, metadata) of a safetensors file, without the safetensors package."""
    data = Path(path).read_bytes()
    (size,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + size])
    metadata = header.pop("__metadata__", {})
    body = data[8 + size :]
    tensors = {}
    for name, entry in header.items():
        start, end = entry["data_offsets"]
        dtype = SAFETENSORS_DTYPES[entry["dtype"]]
        tensors[name] = np.frombuffer(body[start:end], dtype=dtype).reshape(entry["shape"])
    return tensors, metadata


def frame(rng, height, width):
    return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)


def state_flag(state):
    return "--state=" + ",".join(repr(float(v)) for v in state)


@pytest.fixture(scope="module")
def push():
    return vla.Policy.load(PUSH, precision="f32")


def push_example():
    example = json.loads((PUSH / "example.json").read_text())
    return example["prompt"], np.array(example["state"], dtype=np.float32)


# ---- frames + prompt + state = vla infer ---------------------------------------------------

# (checkpoint, tokenizer, cameras with frame sizes, prompt, state length) per family.
FRAME_CASES = {
    "pi05-push-v3": (PUSH, None, {"base_0_rgb": (120, 160)}, None, None),
    "pi0-f32_1cam": (FIXTURES / "pi0_f32_1cam/checkpoint", FIXTURES / "pi0_f32_1cam/tokenizer.json",
                     {"base_0_rgb": (40, 48)}, "pick up the bowl", 8),
    "groot-lerobot": (FIXTURES / "groot_tiny/lerobot", FIXTURES / "groot_tiny/eagle",
                      {"front": (64, 80), "wrist": (60, 72)}, "pick up the cube", 5),
}


@pytest.mark.parametrize("case", sorted(FRAME_CASES))
def test_frames_prompt_state_equal_vla_infer_bit_for_bit(case, tmp_path):
    model, tokenizer, cameras, prompt, state_len = FRAME_CASES[case]
    rng = np.random.default_rng(7)
    if prompt is None:
        prompt, state = push_example()
    else:
        state = rng.normal(size=state_len).astype(np.float32)
    images = {name: frame(rng, h, w) for name, (h, w) in cameras.items()}
    flags = []
    for name, image in images.items():
        write_png(tmp_path / f"{name}.png", image)
        flags += ["--image", f"{name}={tmp_path / f'{name}.png'}"]
    if tokenizer is not None:
        flags += ["--tokenizer", tokenizer]
    policy = vla.Policy.load(model, precision="f32", tokenizer=tokenizer)
    assert policy.spec.family == FAMILY_OF_CASE[case.split("-")[0]]
    for seed in (0, 11):
        reply = cli_json("infer", "--model", model, *flags, "--prompt", prompt, state_flag(state), "--seed", seed)
        chunk = policy.infer(images, prompt, state, seed=seed)
        finite_equal(chunk.actions, cli_actions(reply))
        assert chunk.actions.dtype == np.float32
        assert chunk.actions.shape == (policy.spec.chunk_size, policy.spec.action_dim)
        assert (chunk.horizon, chunk.strategy) == (reply["horizon"], reply["strategy"])
        assert (chunk.forward, chunk.backward) == (reply.get("forward"), reply.get("backward"))
        assert set(chunk.timings) == set(reply["timings_ms"]) == {"load", "infer", "horizon"}


def test_later_chunks_take_the_next_seeds_as_vla_serve_does(push, tmp_path):
    prompt, state = push_example()
    image = frame(np.random.default_rng(3), 64, 64)
    write_png(tmp_path / "f.png", image)
    first = push.infer({"base_0_rgb": image}, prompt, state, seed=40)
    second = push.infer({"base_0_rgb": image}, prompt, state)
    reply = cli_json("infer", "--model", PUSH, "--image", tmp_path / "f.png", "--prompt", prompt, state_flag(state), "--seed", 41)
    finite_equal(second.actions, cli_actions(reply))
    assert np.isfinite(first.actions).all() and not np.array_equal(first.actions, second.actions)


def test_rtc_prefix_and_delay_equal_vla_infer(push, tmp_path):
    prompt, state = push_example()
    image = frame(np.random.default_rng(5), 64, 64)
    write_png(tmp_path / "f.png", image)
    previous = push.infer({"base_0_rgb": image}, prompt, state, seed=1).actions
    prefix = np.ascontiguousarray(previous[5:], dtype=np.float32)
    np.save(tmp_path / "prev.npy", prefix)
    guided = push.infer({"base_0_rgb": image}, prompt, state, seed=2, rtc={"prefix": prefix, "delay": 3})
    reply = cli_json("infer", "--model", PUSH, "--image", tmp_path / "f.png", "--prompt", prompt, state_flag(state),
                     "--seed", 2, "--rtc-prefix", tmp_path / "prev.npy", "--rtc-delay", 3)
    finite_equal(guided.actions, cli_actions(reply))
    unguided = push.infer({"base_0_rgb": image}, prompt, state, seed=2)
    assert not np.array_equal(guided.actions, unguided.actions)
    settings = {"horizon": 6, "schedule": "exp", "max_guidance": 2.5}
    tuned = push.infer({"base_0_rgb": image}, prompt, state, seed=2, rtc={"prefix": prefix, "delay": 3, **settings})
    reply = cli_json("infer", "--model", PUSH, "--image", tmp_path / "f.png", "--prompt", prompt, state_flag(state),
                     "--seed", 2, "--rtc-prefix", tmp_path / "prev.npy", "--rtc-delay", 3,
                     "--rtc-horizon", 6, "--rtc-schedule", "exp", "--rtc-max-guidance", 2.5)
    finite_equal(tuned.actions, cli_actions(reply))
    assert not np.array_equal(tuned.actions, guided.actions)


def test_rtc_on_the_raw_path_equals_vla_infer_inputs(tmp_path):
    model = FIXTURES / "tiny_f32_1cam/checkpoint"
    inputs = FIXTURES / "tiny_f32_1cam/reference.safetensors"
    policy = vla.Policy.load(model, precision="f32", raw=True)
    # The remainder is in the model's space here (rows × action width), as the raw path reports.
    prefix = np.ascontiguousarray(policy.infer_raw(str(inputs), seed=1).actions[4:])
    np.save(tmp_path / "prev.npy", prefix)
    guided = policy.infer_raw(str(inputs), rtc={"prefix": prefix, "delay": 2})
    reply = cli_json("infer", "--model", model, "--inputs", inputs, "--rtc-prefix", tmp_path / "prev.npy", "--rtc-delay", 2)
    finite_equal(guided.actions, cli_actions(reply))
    assert not np.array_equal(guided.actions, policy.infer_raw(str(inputs)).actions)


def test_float_chw_frames_equal_uint8_hwc_frames(push):
    prompt, state = push_example()
    image = frame(np.random.default_rng(9), 72, 96)
    as_camera = push.infer({"base_0_rgb": image}, prompt, state, seed=5)
    # lerobot's batches: float32 in [0, 1], (1, 3, H, W), the full feature name.
    batch = (image.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
    as_lerobot = push.infer({"observation.images.base_0_rgb": batch}, prompt, state, seed=5)
    finite_equal(as_lerobot.actions, as_camera.actions)
    # A strided view (not C-contiguous) reads the same pixels.
    strided = np.ascontiguousarray(image.transpose(1, 0, 2)).transpose(1, 0, 2)
    assert not strided.flags["C_CONTIGUOUS"]
    finite_equal(push.infer({"base_0_rgb": strided}, prompt, state, seed=5).actions, as_camera.actions)


# ---- the raw path of every family = vla infer --inputs -------------------------------------


@pytest.mark.parametrize("case", sorted(RAW_CASES))
def test_raw_inputs_equal_vla_infer_inputs_bit_for_bit(case):
    checkpoint, inputs, extra = RAW_CASES[case]
    model, inputs = FIXTURES / checkpoint, FIXTURES / inputs
    flags, eagle = [], None
    if extra == ["eagle"]:
        eagle = FIXTURES / "groot_tiny/eagle/config.json"
        flags = ["--eagle-config", eagle]
    reply = cli_json("infer", "--model", model, "--inputs", inputs, *flags)
    policy = vla.Policy.load(model, precision="f32", raw=True, eagle_config=eagle)
    assert policy.spec.raw and policy.spec.family == FAMILY_OF_CASE[case.split("-")[0]]
    tensors, _ = read_safetensors(inputs)
    from_dict = policy.infer_raw(tensors)
    from_file = policy.infer_raw(str(inputs))
    want = cli_actions(reply)
    finite_equal(from_dict.actions, want)
    finite_equal(from_file.actions, want)
    assert from_dict.horizon == reply["horizon"]
    assert set(from_dict.timings) == set(reply["timings_ms"]) == {"load", "prefix", "denoise", "horizon"}


def test_raw_bool_masks_are_taken_as_uint8():
    model = FIXTURES / "tiny_f32_1cam/checkpoint"
    tensors, _ = read_safetensors(FIXTURES / "tiny_f32_1cam/reference.safetensors")
    policy = vla.Policy.load(model, precision="f32", raw=True)
    as_bool = dict(tensors, image_mask0=tensors["image_mask0"].astype(bool), token_mask=tensors["token_mask"].astype(bool))
    finite_equal(policy.infer_raw(as_bool).actions, policy.infer_raw(tensors).actions)


def test_a_hub_id_loads_from_the_cache_as_vla_infer_does(tmp_path, monkeypatch):
    # The cache layout huggingface_hub writes, offline: refs/main names the snapshot.
    repo = tmp_path / "hub" / "models--someone--push-v3"
    snapshot = repo / "snapshots" / "0123abc"
    snapshot.mkdir(parents=True)
    for file in PUSH.iterdir():
        (snapshot / file.name).write_bytes(file.read_bytes())
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("0123abc")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    prompt, state = push_example()
    image = frame(np.random.default_rng(4), 48, 64)
    write_png(tmp_path / "f.png", image)
    chunk = vla.Policy.load("someone/push-v3", precision="f32").infer({"base_0_rgb": image}, prompt, state, seed=6)
    out = subprocess.run(
        [str(VLA_BIN), "infer", "--model", "someone/push-v3", "--image", str(tmp_path / "f.png"), "--prompt", prompt,
         state_flag(state), "--seed", "6", "--json"],
        capture_output=True, text=True, timeout=600, env=dict(os.environ),
    )
    assert out.returncode == 0, out.stderr
    finite_equal(chunk.actions, cli_actions(json.loads(out.stdout)))
    message = refused(lambda: vla.Policy.load("someone/not-cached"))
    assert "not in the local cache" in message and "HF_HUB_OFFLINE" in message


# ---- vla.horizon = vla horizon -------------------------------------------------------------


def test_horizon_equals_vla_horizon_on_a_dump(tmp_path):
    model = FIXTURES / "tiny_f32_1cam/checkpoint"
    inputs = FIXTURES / "tiny_f32_1cam/reference.safetensors"
    dump = tmp_path / "dump.safetensors"
    cli_json("infer", "--model", model, "--inputs", inputs, "--capture-steps", "all", "--dump-attention", dump)
    tensors, metadata = read_safetensors(dump)
    captured = json.loads(metadata["captured_steps"])
    attention = tensors["attention"]
    assert np.isfinite(attention).all() and len(captured) == attention.shape[0] > 3
    for step in (0, 2, captured[-1]):
        want = cli_json("horizon", "--attention", dump, "--step", step)
        got = vla.horizon(attention, step=step, captured_steps=captured)
        assert (got.horizon, got.forward, got.backward) == (want["horizon"], want["forward"], want["backward"])
        one = attention[captured.index(step)]
        assert vla.horizon(one).horizon == want["horizon"]
    # The same capture from the package: the dump's attention, and the chunk's own decision.
    policy = vla.Policy.load(model, precision="f32", raw=True)
    chunk = policy.infer_raw(str(inputs), capture="all")
    assert chunk.captured_steps == captured
    finite_equal(chunk.attention, attention)
    assert vla.horizon(chunk).horizon == chunk.horizon == cli_json("horizon", "--attention", dump)["horizon"]
    tuned = cli_json("horizon", "--attention", dump, "--q", 0.5, "--tau", 0.1)
    got = vla.horizon(attention, strategy="autohorizon:0.5:0.1:2", captured_steps=captured)
    assert (got.horizon, got.forward, got.backward) == (tuned["horizon"], tuned["forward"], tuned["backward"])


# ---- errors: VlaError with the engine's one-line message ------------------------------------


def refused(call):
    with pytest.raises(vla.VlaError) as info:
        call()
    message = str(info.value)
    assert isinstance(info.value, ValueError) and "\n" not in message and message
    return message


def test_bad_input_raises_vla_error_with_the_engines_message(push, tmp_path):
    prompt, state = push_example()
    image = frame(np.random.default_rng(1), 32, 32)
    write_png(tmp_path / "f.png", image)
    base = ["infer", "--model", PUSH, "--prompt", prompt]

    message = refused(lambda: push.infer({"top_camera": image}, prompt, state))
    assert message == cli_error(*base, "--image", f"top_camera={tmp_path / 'f.png'}", state_flag(state))
    assert "unknown camera `top_camera`" in message and "base_0_rgb" in message

    message = refused(lambda: push.infer({"base_0_rgb": image}, prompt, state[:5]))
    assert message == cli_error(*base, "--image", tmp_path / "f.png", state_flag(state[:5]))
    assert "5 values" in message and "13" in message

    bad = state.copy()
    bad[3] = np.nan
    assert refused(lambda: push.infer({"base_0_rgb": image}, prompt, bad)) == "state value 3 is NaN; the state must be finite"
    bad[3] = np.inf
    assert "state value 3 is inf" in refused(lambda: push.infer({"base_0_rgb": image}, prompt, bad))

    assert "dtype int32" in refused(lambda: push.infer({"base_0_rgb": image.astype(np.int32)}, prompt, state))
    assert "shape [32, 32, 4]" in refused(lambda: push.infer({"base_0_rgb": np.zeros((32, 32, 4), np.uint8)}, prompt, state))
    assert "outside [0, 1]" in refused(lambda: push.infer({"base_0_rgb": image.astype(np.float32)}, prompt, state))
    assert refused(lambda: push.infer({"base_0_rgb": image}, prompt, state, seed=-1)) == (
        "seed -1: a whole number from 0 to 2**64 - 1")
    assert "prompt is empty" in refused(lambda: push.infer({"base_0_rgb": image}, "  ", state))
    assert "noise has shape" in refused(lambda: push.infer({"base_0_rgb": image}, prompt, state, noise=np.zeros((3, 3))))
    assert "rtc prefix" in refused(
        lambda: push.infer({"base_0_rgb": image}, prompt, state, rtc={"prefix": np.zeros((4, 9), np.float32), "delay": 1})
    )
    assert "unknown key 'horizn'" in refused(
        lambda: push.infer({"base_0_rgb": image}, prompt, state, rtc={"prefix": state[:4].reshape(1, 4), "delay": 1, "horizn": 3})
    )
    # The policy still serves after every refusal.
    assert np.isfinite(push.infer({"base_0_rgb": image}, prompt, state, seed=0).actions).all()


def test_bad_loads_and_raw_inputs_raise_vla_error(tmp_path):
    missing = tmp_path / "no_such_checkpoint"
    message = refused(lambda: vla.Policy.load(missing))
    assert message == cli_error("infer", "--model", missing, "--prompt", "x", "--image", "x.png")
    assert "no such checkpoint directory" in message
    assert "precision `f16`" in refused(lambda: vla.Policy.load(PUSH, precision="f16"))
    assert "strategy `sometimes`" in refused(lambda: vla.Policy.load(PUSH, strategy="sometimes"))
    model = FIXTURES / "tiny_f32_1cam/checkpoint"
    raw = vla.Policy.load(model, precision="f32", raw=True)
    tensors, _ = read_safetensors(FIXTURES / "tiny_f32_1cam/reference.safetensors")
    del tensors["tokens"]
    assert refused(lambda: raw.infer_raw(tensors)) == "inputs: missing tensor `tokens`"
    assert "only infer_raw" in refused(lambda: raw.infer({"base_0_rgb": np.zeros((8, 8, 3), np.uint8)}, "x"))
    assert "static:4" in refused(lambda: vla.horizon(np.eye(4, dtype=np.float32), strategy="static:4"))


# ---- the GIL is released while a chunk is computed -----------------------------------------


def threads_seen_inside(work, calls=4):
    """How often the main thread saw a worker inside `work` (started > done) over `calls`
    calls, polling while the worker runs.

    With a switch interval far longer than the test, a thread holding the GIL keeps it until
    it blocks: the main thread can see the worker inside `work` only if `work` gives the GIL
    up.
    """
    count = {"started": 0, "done": 0}

    def worker():
        for _ in range(calls):
            count["started"] += 1
            work()
            count["done"] += 1

    interval = sys.getswitchinterval()
    sys.setswitchinterval(30.0)
    try:
        thread = threading.Thread(target=worker)
        thread.start()
        seen_inside = 0
        while thread.is_alive():
            if count["started"] > count["done"]:
                seen_inside += 1
            time.sleep(0.0005)  # gives the GIL up, so the worker can start and finish
        thread.join()
    finally:
        sys.setswitchinterval(interval)
    assert count == {"started": calls, "done": calls}
    return seen_inside


def test_another_thread_runs_while_infer_computes():
    policy = vla.Policy.load(DEMO, precision="f32")
    images = {name: frame(np.random.default_rng(2), 224, 224) for name in policy.spec.cameras}
    state = np.zeros(policy.spec.state_dim, dtype=np.float32)
    seen = threads_seen_inside(lambda: policy.infer(images, "pick up the red block", state))
    print(f"main thread ran {seen} times while infer computed")
    assert seen >= 10, seen
    # The control: Python code that keeps the GIL for as long is never seen inside.

    def hold_the_gil():
        deadline = time.perf_counter() + 0.05
        while time.perf_counter() < deadline:
            pass

    assert threads_seen_inside(hold_the_gil) == 0


# ---- the module ------------------------------------------------------------------------------


def test_spec_version_and_types(push):
    spec = push.spec
    assert (spec.family, spec.cameras, spec.state_dim, spec.action_dim, spec.chunk_size) == (
        "π0.5", ["observation.images.base_0_rgb"], 13, 4, 16)
    assert not spec.raw and not spec.every_camera_required
    assert vla.__version__.count(".") == 2 and isinstance(vla.VlaError("x"), ValueError)
    stub = Path(vla.__file__).with_name("__init__.pyi")
    assert stub.is_file() and "def infer_raw" in stub.read_text()
    prompt, state = push_example()
    chunk = push.infer({"base_0_rgb": frame(np.random.default_rng(0), 32, 32)}, prompt, state, capture=True)
    assert chunk.captured_steps == [2] and chunk.attention.shape[:1] == (1,) and np.isfinite(chunk.attention).all()
    finite_equal(chunk.executed, chunk.actions[: chunk.horizon])
