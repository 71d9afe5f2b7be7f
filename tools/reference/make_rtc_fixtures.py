#!/usr/bin/env python
"""Ground truth for Real-Time Chunking (RTC) exactly as lerobot 0.6.1 computes it for PI05.

    /work/venv/ref/bin/python tools/reference/make_rtc_fixtures.py [--out tests/fixtures/rtc]

Writes (see docs/rtc-lerobot.md for the format and the maths):

tests/fixtures/rtc/meta.json          index of every case (scalars), checkpoints used, f32-vs-f64
                                      numbers, versions, command line
tests/fixtures/rtc/raw.safetensors    raw-inputs path: checkpoint + inputs of tests/fixtures/tiny_f32_1cam
                                      (PI05Pytorch.sample_actions with RTC), keys "<case>.<what>"
tests/fixtures/rtc/pipeline.safetensors frames + prompt + state path: checkpoint + processors of
                                      tests/fixtures/lerobot_pipeline, chunk 1 -> remainder -> chunk 2 as
                                      lerobot's RTCInferenceEngine (lerobot/rollout/inference/rtc.py) does it
tests/fixtures/rtc/pipeline/*.png     the frames of the second observation (chunk 1 uses the frames of
                                      tests/fixtures/lerobot_pipeline)

Nothing is re-implemented: RTC is switched on the way lerobot does it (``policy.config.rtc_config =
RTCConfig(...); policy.init_rtc_processor()``, lerobot/rollout/context.py) and the numbers are what
``PI05Pytorch.sample_actions`` / ``PI05Policy.predict_action_chunk`` return. The only code taken from a
lerobot module that cannot be imported here (lerobot.rollout needs the `datasets` extra) is
``_normalize_prev_actions_length``, read from the installed file with ``ast`` and executed unchanged.

The float64 comparison runs the same lerobot code with every hard-coded float32 turned into float64
(``float32_becomes``: Tensor.to/.float/.type, torch factories, F.softmax's dtype, default dtype) on the
same f32 weights upcast to f64; forward hooks assert that no module output stays in float32.
"""
from __future__ import annotations

import argparse
import ast
import contextlib
import json
import math
import platform
import shlex
import sys
import textwrap
import time as _time
from pathlib import Path
from unittest import mock

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pi05_ref import load_reference_model, patched_sizes, read_checkpoint_config  # noqa: E402

import lerobot  # noqa: E402
import lerobot.policies.rtc.modeling_rtc as modeling_rtc  # noqa: E402
import transformers  # noqa: E402
from lerobot.configs import RTCAttentionSchedule  # noqa: E402
from lerobot.policies.rtc import ActionQueue, RTCConfig, RTCProcessor, reanchor_relative_rtc_prefix  # noqa: E402
from lerobot.policies.utils import prepare_observation_for_inference  # noqa: E402
from lerobot.processor import NormalizerProcessorStep, RelativeActionsProcessorStep  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RAW_FIXTURE = "tests/fixtures/tiny_f32_1cam"
PIPE_FIXTURE = "tests/fixtures/lerobot_pipeline"
TOKENIZER_JSON = "crates/preprocess/tests/fixtures/tokenizer.json"
TASK = "put the_red block\nin the bowl  "  # the prompt of tests/fixtures/lerobot_pipeline
SCHEDULES = {"zeros": RTCAttentionSchedule.ZEROS, "ones": RTCAttentionSchedule.ONES,
             "linear": RTCAttentionSchedule.LINEAR, "exp": RTCAttentionSchedule.EXP}
DEFAULT = RTCConfig()  # enabled=True, LINEAR, max_guidance_weight=10.0, execution_horizon=10


# ----------------------------------------------------------------------------------------------
# float64 version of the same computation
# ----------------------------------------------------------------------------------------------


@contextlib.contextmanager
def float32_becomes(target: torch.dtype):
    """Run lerobot/transformers code with every explicit float32 replaced by `target`.

    Patches Tensor.to / .float / .type, the torch factories' dtype argument, F.softmax's dtype and
    the default dtype (RTC's torch.zeros padding, prefix weights and torch.as_tensor scalars use
    it). With target=float32 every patched call is the original call (checked bit for bit)."""
    f32 = torch.float32

    def swap(d):
        return target if d is f32 else d

    T = torch.Tensor
    o_to, o_float, o_type = T.to, T.float, T.type

    def to(self, *a, **k):
        a = tuple(swap(x) if isinstance(x, torch.dtype) else x for x in a)
        if "dtype" in k:
            k["dtype"] = swap(k["dtype"])
        return o_to(self, *a, **k)

    def flt(self, *a, **k):
        return o_to(self, target) if target is not f32 else o_float(self, *a, **k)

    def typ(self, dtype=None, *a, **k):
        if dtype is None:
            return o_type(self)
        return o_type(self, swap(dtype), *a, **k)

    def wrap(fn):
        def inner(*a, **k):
            if "dtype" in k:
                k["dtype"] = swap(k["dtype"])
            return fn(*a, **k)
        return inner

    factories = ["tensor", "as_tensor", "zeros", "ones", "full", "empty", "arange", "linspace",
                 "zeros_like", "ones_like", "full_like", "empty_like", "normal"]
    saved = {n: getattr(torch, n) for n in factories}
    o_softmax = torch.nn.functional.softmax

    def softmax(input, dim=None, _stacklevel=3, dtype=None):
        return o_softmax(input, dim=dim, _stacklevel=_stacklevel, dtype=swap(dtype))

    prev_default = torch.get_default_dtype()
    T.to, T.float, T.type = to, flt, typ
    for n, fn in saved.items():
        setattr(torch, n, wrap(fn))
    torch.nn.functional.softmax = softmax
    torch.set_default_dtype(target)
    try:
        yield
    finally:
        T.to, T.float, T.type = o_to, o_float, o_type
        for n, fn in saved.items():
            setattr(torch, n, fn)
        torch.nn.functional.softmax = o_softmax
        torch.set_default_dtype(prev_default)


def to_float64_model(model):
    """The f32 model's values upcast to f64; buffers that were *computed* in f32 recomputed in f64."""
    model = model.to(torch.float64)
    pwe = model.paligemma_with_expert
    for lm in (pwe.paligemma.model.language_model, pwe.gemma_expert.model):
        rot = lm.rotary_emb
        hd = rot.inv_freq.shape[0] * 2
        base = lm.config.rope_parameters["rope_theta"] if hasattr(lm.config, "rope_parameters") else 10000.0
        inv = 1.0 / (base ** (torch.arange(0, hd, 2, dtype=torch.int64).to(torch.float64) / hd))
        assert torch.allclose(inv, rot.inv_freq, rtol=1e-6), "rotary inv_freq"
        rot.inv_freq = inv
        if hasattr(rot, "original_inv_freq"):
            rot.original_inv_freq = inv
    emb = pwe.paligemma.model.language_model.embed_tokens
    if hasattr(emb, "embed_scale"):
        emb.embed_scale = torch.tensor(math.sqrt(emb.weight.shape[1]), dtype=torch.float64)
    for name, b in model.named_buffers():
        assert not b.is_floating_point() or b.dtype == torch.float64, name
    return model


def dtype_guard(model, dtype):
    """Forward hooks asserting that every floating module output has `dtype` (catches f32 leaks)."""
    bad = []

    def walk(o, name):
        if isinstance(o, torch.Tensor):
            if o.is_floating_point() and o.dtype != dtype:
                bad.append((name, o.dtype))
        elif isinstance(o, (tuple, list)):
            for x in o:
                walk(x, name)
        elif isinstance(o, dict):
            for x in o.values():
                walk(x, name)

    hooks = [m.register_forward_hook(lambda mod, inp, out, n=n: walk(out, n)) for n, m in model.named_modules()]
    return hooks, bad


# ----------------------------------------------------------------------------------------------
# lerobot RTC on / off, recording
# ----------------------------------------------------------------------------------------------


def set_rtc(target, rtc_config: RTCConfig | None):
    """lerobot/rollout/context.py: `policy.config.rtc_config = ...; policy.init_rtc_processor()`.
    `target` is a PI05Policy, or a bare PI05Pytorch (what load_reference_model returns), for which
    this does what PI05Policy.init_rtc_processor does to its .model."""
    target.config.rtc_config = rtc_config
    if hasattr(target, "init_rtc_processor"):
        target.init_rtc_processor()
    else:
        target.rtc_processor = RTCProcessor(rtc_config) if rtc_config is not None else None
    proc = target.rtc_processor
    return proc


class StepRecorder:
    """Wraps RTCProcessor.denoise_step (instance attribute; euler_integrate calls it by keyword) and
    records its inputs, the unguided v_t of lerobot's denoiser and the guided result. Only clones."""

    def __init__(self, proc: RTCProcessor):
        self.orig = proc.denoise_step
        self.rows = []
        proc.denoise_step = self

    def __call__(self, x_t, prev_chunk_left_over, inference_delay, time, original_denoise_step_partial,
                 execution_horizon=None):
        base = {}

        def partial(x):
            v = original_denoise_step_partial(x)
            base["v"] = v.detach().clone()
            return v

        out = self.orig(x_t=x_t, prev_chunk_left_over=prev_chunk_left_over, inference_delay=inference_delay,
                        time=time, original_denoise_step_partial=partial, execution_horizon=execution_horizon)
        self.rows.append({"time": time, "x_t": x_t.detach().clone(), "v_base": base["v"],
                          "v_guided": out.detach().clone()})
        return out


def tracker_steps(proc: RTCProcessor):
    steps = proc.get_all_debug_steps()
    steps.sort(key=lambda s: -s.time)  # time runs 1 -> 1/N
    return steps


# ----------------------------------------------------------------------------------------------
# raw-inputs path (tests/fixtures/tiny_f32_1cam)
# ----------------------------------------------------------------------------------------------


def raw_cases():
    """(name, schedule, inference_delay, execution_horizon arg (None: config default 10),
    max_guidance_weight, remainder start row s, width, ndim). The remainder is prev[:, s:, :width]."""
    c = []
    # every schedule x delays 0, 1, 3 and 7 (> H and > T_prev: start = min(delay, H)); H=5 < T_prev=6
    for sch in SCHEDULES:
        for d in (0, 1, 3, 7):
            c.append((f"{sch}_d{d}_h5_s4", sch, d, 5, 10.0, 4, 32, 3))
    # execution horizon below (4), equal to (6) and above (9, and the config default 10) T_prev = 6
    for sch in SCHEDULES:
        for h in (4, 6, 9, None):
            c.append((f"{sch}_d2_h{h if h is not None else 'default'}_s4", sch, 2, h, 10.0, 4, 32, 3))
    # max_guidance_weight caps
    for g in (1.0, 100.0):
        c.append((f"linear_d3_h5_s4_g{g:g}", "linear", 3, 5, g, 4, 32, 3))
    c.append(("exp_d3_hdefault_s4_g100", "exp", 3, None, 100.0, 4, 32, 3))
    # remainder width = action_dim (7, what predict_action_chunk returns), zero-padded to 32 by lerobot
    c.append(("linear_d3_h5_s4_w7", "linear", 3, 5, 10.0, 4, 7, 3))
    c.append(("ones_d3_h5_s4_w7", "ones", 3, 5, 10.0, 4, 7, 3))
    c.append(("linear_d3_h5_s4_w7_2d", "linear", 3, 5, 10.0, 4, 7, 2))  # (T_prev, A) as the RTC engine passes it
    # remainder as long as the chunk (no row padding), and a very short one (H clamped to 2)
    c.append(("linear_d3_hdefault_s0", "linear", 3, None, 10.0, 0, 32, 3))
    c.append(("linear_d3_hdefault_s0_w7", "linear", 3, None, 10.0, 0, 7, 3))
    c.append(("linear_d3_h5_s8", "linear", 3, 5, 10.0, 8, 32, 3))
    c.append(("exp_d1_hdefault_s8_w7", "exp", 1, None, 10.0, 8, 7, 3))
    return c


def load_raw_inputs(ref):
    n = sum(1 for k in ref if k.startswith("image_mask"))
    images = [ref[f"image{i}"] for i in range(n)]
    masks = [ref[f"image_mask{i}"].bool() for i in range(n)]
    return images, masks, ref["tokens"], ref["token_mask"].bool(), ref["noise"]


def sample(model, inputs, noise, dtype=torch.float32, **rtc):
    images, masks, tokens, token_mask = inputs
    with torch.no_grad():
        return model.sample_actions([im.clone().to(dtype) for im in images], [m.clone() for m in masks],
                                    tokens.clone(), token_mask.clone(), noise=noise.clone().to(dtype), **rtc)


def run_raw(out: Path, meta: dict):
    ref = load_file(str(ROOT / RAW_FIXTURE / "reference.safetensors"))
    images, masks, tokens, token_mask, noise = load_raw_inputs(ref)
    inputs = (images, masks, tokens, token_mask)
    model = load_reference_model(ROOT / RAW_FIXTURE / "checkpoint", dtype="float32")
    cfg = model.config
    steps, chunk, max_dim = cfg.num_inference_steps, cfg.chunk_size, cfg.max_action_dim
    action_dim = cfg.output_features["action"].shape[0]
    tensors = {}

    # plain (no RTC): must equal the committed reference exactly
    set_rtc(model, None)
    plain = sample(model, inputs, noise)
    # The committed reference was made on another machine; CPU kernels may round differently.
    plain_vs_committed = float((plain - ref["actions"]).abs().max())
    assert plain_vs_committed < 1e-5, plain_vs_committed
    tensors["plain.actions"] = plain
    # RTC enabled but no remainder (the first chunk): lerobot returns the plain velocity
    set_rtc(model, RTCConfig())
    none_out = sample(model, inputs, noise, inference_delay=3, prev_chunk_left_over=None)
    assert torch.equal(none_out, plain), "RTC with prev_chunk_left_over=None differs from plain"
    tensors["rtc_no_remainder.actions"] = none_out

    # the previous chunk: lerobot's own plain sample from other noise, same observation
    g = torch.Generator().manual_seed(20251)
    prev_noise = torch.randn((1, chunk, max_dim), generator=g, dtype=torch.float32)
    set_rtc(model, None)
    prev = sample(model, inputs, prev_noise)
    tensors["prev_chunk.noise"] = prev_noise
    tensors["prev_chunk.actions"] = prev

    model64 = to_float64_model(load_reference_model(ROOT / RAW_FIXTURE / "checkpoint", dtype="float32"))
    # identity check of the precision patch: with target float32 it changes nothing
    with float32_becomes(torch.float32):
        set_rtc(model, RTCConfig())
        chk = sample(model, inputs, noise, inference_delay=3, prev_chunk_left_over=prev[:, 4:].clone(),
                     execution_horizon=5)
    set_rtc(model, RTCConfig())
    chk_ref = sample(model, inputs, noise, inference_delay=3, prev_chunk_left_over=prev[:, 4:].clone(),
                     execution_horizon=5)
    assert torch.equal(chk, chk_ref), "float32_becomes(float32) is not an identity"
    with float32_becomes(torch.float64):
        set_rtc(model64, None)
        hooks, bad = dtype_guard(model64, torch.float64)
        plain64 = sample(model64, inputs, noise, dtype=torch.float64)
        for h in hooks:
            h.remove()
        assert not bad, f"float32 leaked in the float64 run: {bad[:5]}"
        assert plain64.dtype == torch.float64
    tensors["plain.actions_f64"] = plain64
    plain_f64_diff = float((plain.double() - plain64).abs().max())

    cases_meta = []
    debug_equal_checked = False
    t0 = _time.time()
    for name, sch, d, h, gmax, s, width, ndim in raw_cases():
        rem = prev[:, s:, :width].clone()
        if ndim == 2:
            rem = rem[0]
        rc = RTCConfig(prefix_attention_schedule=SCHEDULES[sch], max_guidance_weight=gmax, debug=True)
        proc = set_rtc(model, rc)
        rec = StepRecorder(proc)
        kw = dict(inference_delay=d, prev_chunk_left_over=rem.clone(), execution_horizon=h)
        act = sample(model, inputs, noise, **kw)
        if not debug_equal_checked:
            set_rtc(model, RTCConfig(prefix_attention_schedule=SCHEDULES[sch], max_guidance_weight=gmax))
            assert torch.equal(sample(model, inputs, noise, **kw), act), "debug tracking changed the output"
            debug_equal_checked = True
        tr = tracker_steps(proc)
        assert len(tr) == steps and len(rec.rows) == steps
        # the correction lerobot takes equals the weighted error itself (v_t is outside the graph)
        corr_is_err = all(torch.equal(st.correction, st.err) for st in tr)
        assert corr_is_err, name
        gw = torch.stack([torch.as_tensor(st.guidance_weight, dtype=torch.float32).reshape(()) for st in tr])
        weights = tr[0].weights.reshape(-1)
        eff_h = tr[0].execution_horizon
        # recompute the step from the recorded pieces (documents the formula; exact in f32)
        for row, st in zip(rec.rows, tr):
            x1 = row["x_t"] - row["time"] * row["v_base"]
            padded = torch.zeros(1, chunk, max_dim)
            r3 = rem if rem.ndim == 3 else rem[None]
            padded[:, : r3.shape[1], : r3.shape[2]] = r3
            err = (padded - x1) * weights[None, :, None]
            assert torch.equal(err, st.err), name
            assert torch.equal(row["v_guided"], row["v_base"] - st.guidance_weight * err), name

        # float64 run of the same case
        with float32_becomes(torch.float64):
            set_rtc(model64, RTCConfig(prefix_attention_schedule=SCHEDULES[sch], max_guidance_weight=gmax))
            act64 = sample(model64, inputs, noise, dtype=torch.float64, inference_delay=d,
                           prev_chunk_left_over=rem.clone().to(torch.float64), execution_horizon=h)
        d64 = float((act.double() - act64).abs().max())
        dplain = float((act - plain).abs().max())
        tensors[f"{name}.prev_chunk_left_over"] = rem
        tensors[f"{name}.actions"] = act
        tensors[f"{name}.actions_f64"] = act64
        tensors[f"{name}.prefix_weights"] = weights.to(torch.float32)
        tensors[f"{name}.guidance_weight"] = gw
        if name == "linear_d3_h5_s4":  # one full per-step trace
            for key in ("x_t", "v_base", "v_guided"):
                tensors[f"{name}.trace.{key}"] = torch.cat([r[key] for r in rec.rows])
            tensors[f"{name}.trace.err"] = torch.cat([st.err for st in tr])
            tensors[f"{name}.trace.x1_t"] = torch.cat([st.x1_t for st in tr])
        cases_meta.append({
            "name": name, "schedule": sch, "prefix_attention_schedule": SCHEDULES[sch].value,
            "inference_delay": d, "execution_horizon": h, "execution_horizon_config": rc.execution_horizon,
            "execution_horizon_effective": eff_h, "max_guidance_weight": gmax,
            "remainder": {"from": f"prev_chunk.actions[:, {s}:, :{width}]" + ("[0]" if ndim == 2 else ""),
                          "shape": list(rem.shape)},
            "prefix_weights": [float(x) for x in weights],
            "guidance_weight": [float(x) for x in gw],
            "max_abs_diff_vs_plain": dplain, "max_abs_diff_f32_vs_f64": d64,
        })
        print(f"  {name:28s} H_eff={eff_h} |rtc-plain|={dplain:.3g} |f32-f64|={d64:.3g}", flush=True)
    print(f"raw cases: {len(cases_meta)} in {_time.time() - t0:.0f}s", flush=True)

    save_file({k: v.contiguous() for k, v in tensors.items()}, str(out / "raw.safetensors"))
    d64s = [c["max_abs_diff_f32_vs_f64"] for c in cases_meta]
    meta["raw"] = {
        "file": "raw.safetensors",
        "checkpoint": f"{RAW_FIXTURE}/checkpoint",
        "inputs": f"{RAW_FIXTURE}/reference.safetensors (image0, image_mask0, tokens, token_mask, noise)",
        "call": "PI05Pytorch.sample_actions(images, img_masks, tokens, masks, noise=noise, "
                "inference_delay=, prev_chunk_left_over=, execution_horizon=) with "
                "config.rtc_config = RTCConfig(prefix_attention_schedule=, max_guidance_weight=) and "
                "model.rtc_processor = RTCProcessor(config.rtc_config)",
        "chunk_size": chunk, "max_action_dim": max_dim, "action_dim": action_dim, "num_inference_steps": steps,
        "prev_chunk": "prev_chunk.actions = lerobot's plain sample_actions on the same inputs with "
                      "prev_chunk.noise = torch.randn((1,10,32), generator=torch.Generator().manual_seed(20251)); "
                      "each case's remainder is the tail of it given in cases[].remainder.from",
        "plain_max_abs_diff_vs_tiny_f32_1cam_reference": plain_vs_committed,
        "rtc_with_no_remainder_equals_plain": True,
        "correction_equals_err_bitwise": True,
        "f32_vs_f64": {
            "max_abs_diff_plain": plain_f64_diff,
            "max_abs_diff_rtc_cases": max(d64s),
            "median_abs_diff_rtc_cases": float(np.median(d64s)),
            "exceeds_1e-4": max(d64s + [plain_f64_diff]) > 1e-4,
            "how": "same lerobot code, weights upcast to f64 (rotary inv_freq, embed scale recomputed in f64), "
                   "every explicit float32 in lerobot/transformers mapped to float64 (float32_becomes), "
                   "forward hooks assert no float32 module output; *.actions_f64 hold the f64 outputs",
        },
        "cases": cases_meta,
    }


# ----------------------------------------------------------------------------------------------
# frames + prompt + state path (tests/fixtures/lerobot_pipeline)
# ----------------------------------------------------------------------------------------------


def frame(seed: int, w: int, h: int) -> np.ndarray:
    """Same generator as make_pipeline_fixtures.frame."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx * 255 / max(w - 1, 1), yy * 255 / max(h - 1, 1), (xx + yy) * 127 / (w + h)], -1)
    return np.clip(base + rng.normal(0, 40, base.shape), 0, 255).astype(np.uint8)


def lerobot_normalize_prev_actions_length():
    """lerobot.rollout.inference.rtc._normalize_prev_actions_length, from the installed source."""
    path = Path(lerobot.__file__).parent / "rollout/inference/rtc.py"
    text = path.read_text()
    node = next(n for n in ast.parse(text).body if getattr(n, "name", None) == "_normalize_prev_actions_length")
    ns = {"torch": torch}
    exec(textwrap.dedent(ast.get_source_segment(text, node)), ns)
    return ns["_normalize_prev_actions_length"], str(path.relative_to(Path(lerobot.__file__).parent.parent))


def pipeline_cases():
    """delay0: the real delay RTCInferenceEngine gives queue.merge for chunk 1 (first actions dropped);
    executed: actions the robot took from the queue before chunk 2 is requested; delay: chunk 2's
    inference_delay; horizon: RTCConfig.execution_horizon; reanchor: engine path (relative policy:
    re-anchor the robot-unit remainder on chunk 2's state, normalise, then pad/cut to the horizon) or
    the model-space remainder passed directly."""
    return [
        dict(name="engine_linear_d2_h10", schedule="linear", delay0=0, executed=5, delay=2, horizon=10,
             max_guidance_weight=10.0, reanchor=True),
        dict(name="engine_exp_d3_h4_g5", schedule="exp", delay0=2, executed=3, delay=3, horizon=4,
             max_guidance_weight=5.0, reanchor=True),
        dict(name="direct_linear_d2_h8", schedule="linear", delay0=0, executed=6, delay=2, horizon=8,
             max_guidance_weight=10.0, reanchor=False),
    ]


def run_pipeline(out: Path, meta: dict):
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy
    from transformers import PreTrainedTokenizerFast

    fx = ROOT / PIPE_FIXTURE
    ckpt = fx / "checkpoint"
    ref = load_file(str(fx / "reference.safetensors"))
    config, arch = read_checkpoint_config(ckpt)
    with patched_sizes(arch):
        policy = PI05Policy.from_pretrained(ckpt, config=config)
    policy.eval()
    tok = PreTrainedTokenizerFast(tokenizer_file=str(ROOT / TOKENIZER_JSON), pad_token="<pad>", bos_token="<bos>",
                                  eos_token="<eos>", unk_token="<unk>")
    with mock.patch("transformers.AutoTokenizer.from_pretrained", return_value=tok):
        pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    relative_step = next((s for s in pre.steps if isinstance(s, RelativeActionsProcessorStep) and s.enabled), None)
    normalizer_step = next((s for s in pre.steps if isinstance(s, NormalizerProcessorStep)), None)
    assert relative_step is not None and normalizer_step is not None
    normalize_len, normalize_len_src = lerobot_normalize_prev_actions_length()
    chunk, max_dim = policy.config.chunk_size, policy.config.max_action_dim

    frames1 = {c: np.asarray(Image.open(fx / f"{c}.png").convert("RGB")) for c in ("top", "a_front")}
    frames2 = {"top": frame(21, 40, 31), "a_front": frame(22, 23, 57)}
    (out / "pipeline").mkdir(exist_ok=True)
    for c, img in frames2.items():
        Image.fromarray(img).save(out / "pipeline" / f"{c}_2.png")
        assert np.array_equal(np.asarray(Image.open(out / "pipeline" / f"{c}_2.png")), img)
    state1 = ref["state"].numpy().copy()
    state2 = (state1 + np.array([0.12, -0.08, 0.05, 0.2, -0.15, 0.03], dtype=np.float32)).astype(np.float32)
    noise1 = ref["noise"].clone()
    noise2 = torch.from_numpy(np.random.default_rng(105).standard_normal((1, chunk, max_dim)).astype(np.float32))

    def observe(frames, state):
        # RTCInferenceEngine._rtc_loop: prepare_observation_for_inference, then obs_batch["task"] = [task]
        obs = {f"observation.images.{c}": img.copy() for c, img in frames.items()}
        obs["observation.state"] = state.copy()
        obs = prepare_observation_for_inference(obs, torch.device("cpu"), TASK)
        obs["task"] = [TASK]
        return pre(obs)

    raw_out = {}
    orig_sample = policy.model.sample_actions

    def capture(*a, **k):
        r = orig_sample(*a, **k)
        raw_out["x"] = r.clone()
        return r

    policy.model.sample_actions = capture
    tensors = {
        "obs1.top": torch.from_numpy(frames1["top"].copy()), "obs1.a_front": torch.from_numpy(frames1["a_front"].copy()),
        "obs2.top": torch.from_numpy(frames2["top"].copy()), "obs2.a_front": torch.from_numpy(frames2["a_front"].copy()),
        "obs1.state": torch.from_numpy(state1), "obs2.state": torch.from_numpy(state2),
        "chunk1.noise": noise1, "chunk2.noise": noise2,
    }
    cases_meta = []
    for case in pipeline_cases():
        n = case["name"]
        rc = RTCConfig(prefix_attention_schedule=SCHEDULES[case["schedule"]],
                       max_guidance_weight=case["max_guidance_weight"], execution_horizon=case["horizon"])
        set_rtc(policy, rc)  # lerobot/rollout/context.py
        queue = ActionQueue(rc)
        # chunk 1: the queue is empty -> no remainder; the engine's first delay is 0 (no latency yet)
        b1 = observe(frames1, state1)
        with torch.no_grad():
            a1 = policy.predict_action_chunk(b1, inference_delay=0, prev_chunk_left_over=None, noise=noise1.clone())
        raw1 = raw_out["x"]
        original1 = a1.squeeze(0).clone()
        processed1 = post(a1).squeeze(0)
        chunk1_vs_committed = float((processed1[None] - ref["actions"]).abs().max())
        assert chunk1_vs_committed < 1e-5, chunk1_vs_committed
        assert torch.equal(b1["observation.language.tokens"].to(torch.int64), ref["tokens"])
        queue.merge(original1, processed1, case["delay0"], 0)
        executed = torch.stack([queue.get() for _ in range(case["executed"])])
        # chunk 2: the engine's order: leftover, preprocess (caches the new raw state), re-anchor, length
        idx_before = queue.get_action_index()
        rem_model = queue.get_left_over()
        rem_robot = queue.get_processed_left_over()
        b2 = observe(frames2, state2)
        prev = rem_model
        if case["reanchor"]:
            raw_state = relative_step.get_cached_state()
            assert torch.equal(raw_state[0], torch.from_numpy(state2))
            prev = reanchor_relative_rtc_prefix(prev_actions_absolute=rem_robot, current_state=raw_state,
                                                relative_step=relative_step, normalizer_step=normalizer_step,
                                                policy_device=torch.device("cpu"))
            prev = normalize_len(prev, target_steps=rc.execution_horizon)
        passed = prev.clone()
        with torch.no_grad():
            a2 = policy.predict_action_chunk(b2, inference_delay=case["delay"], prev_chunk_left_over=prev,
                                             noise=noise2.clone())
        raw2 = raw_out["x"]
        processed2 = post(a2)
        # the same chunk 2 without RTC, for contrast
        set_rtc(policy, None)
        b2b = observe(frames2, state2)
        with torch.no_grad():
            a2_plain = policy.predict_action_chunk(b2b, noise=noise2.clone())
        plain2_robot = post(a2_plain)
        p = f"{n}."
        tensors.update({
            p + "chunk1.sample_actions": raw1, p + "chunk1.model": a1, p + "chunk1.robot": processed1[None],
            p + "executed_robot": executed, p + "remainder.model": rem_model, p + "remainder.robot": rem_robot,
            p + "prev_chunk_left_over": passed,
            p + "chunk2.sample_actions": raw2, p + "chunk2.model": a2, p + "chunk2.robot": processed2,
            p + "chunk2_plain.model": a2_plain, p + "chunk2_plain.robot": plain2_robot,
        })
        cases_meta.append({
            **case, "prefix_attention_schedule": SCHEDULES[case["schedule"]].value,
            "action_index_before_chunk2": idx_before,
            "remainder_rows": int(rem_model.shape[0]), "prev_chunk_left_over_shape": list(passed.shape),
            "max_abs_diff_chunk2_rtc_vs_plain_model": float((a2 - a2_plain).abs().max()),
            "max_abs_diff_chunk2_rtc_vs_plain_robot": float((processed2 - plain2_robot).abs().max()),
        })
        print(f"  {n:24s} remainder {tuple(rem_model.shape)} passed {tuple(passed.shape)} "
              f"|rtc-plain| model {cases_meta[-1]['max_abs_diff_chunk2_rtc_vs_plain_model']:.3g}", flush=True)
    policy.model.sample_actions = orig_sample
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(out / "pipeline.safetensors"))
    meta["pipeline"] = {
        "file": "pipeline.safetensors",
        "checkpoint": f"{PIPE_FIXTURE}/checkpoint",
        "tokenizer": f"{PIPE_FIXTURE}/tokenizer.json (stands in for google/paligemma-3b-pt-224)",
        "prompt": TASK,
        "obs1": {"frames": {"top": f"{PIPE_FIXTURE}/top.png", "a_front": f"{PIPE_FIXTURE}/a_front.png"},
                 "state": [float(x) for x in state1], "camera_not_given": "wrist_right"},
        "obs2": {"frames": {"top": "tests/fixtures/rtc/pipeline/top_2.png",
                            "a_front": "tests/fixtures/rtc/pipeline/a_front_2.png"},
                 "state": [float(x) for x in state2], "camera_not_given": "wrist_right"},
        "noise": "chunk1.noise = lerobot_pipeline's noise (np.random.default_rng(5)); chunk2.noise = "
                 "np.random.default_rng(105).standard_normal((1,12,32)) as float32",
        "flow": "lerobot/rollout/inference/rtc.py RTCInferenceEngine._rtc_loop without threads: "
                "policy.config.rtc_config = RTCConfig(...); policy.init_rtc_processor(); chunk 1 = "
                "predict_action_chunk(pre(obs1), inference_delay=0, prev_chunk_left_over=None, noise=chunk1.noise); "
                "ActionQueue.merge(chunk1.model[0], chunk1.robot[0], delay0); `executed` x ActionQueue.get(); "
                "remainder.model = get_left_over(), remainder.robot = get_processed_left_over(); "
                "b2 = pre(obs2); reanchor=true: prev = reanchor_relative_rtc_prefix(remainder.robot, "
                "cached raw state (= obs2.state), relative step, normalizer step) then "
                f"_normalize_prev_actions_length(prev, execution_horizon) ({normalize_len_src}); "
                "reanchor=false: prev = remainder.model as is; chunk 2 = predict_action_chunk(b2, "
                "inference_delay=delay, prev_chunk_left_over=prev, noise=chunk2.noise); robot = post(model)",
        "chunk1_robot_max_abs_diff_vs_lerobot_pipeline_reference": chunk1_vs_committed,
        "cases": cases_meta,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "tests/fixtures/rtc"))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "generator": "tools/reference/make_rtc_fixtures.py",
        "command": "/work/venv/ref/bin/python " + shlex.join(["tools/reference/make_rtc_fixtures.py"] + (argv or sys.argv[1:])),
        "versions": {"lerobot": lerobot.__version__, "torch": torch.__version__,
                     "transformers": transformers.__version__, "python": platform.python_version()},
        "torch_threads": args.threads,
        "rtc_source": str(Path(modeling_rtc.__file__).relative_to(Path(lerobot.__file__).parent.parent)),
        "rtc_config_defaults": {"enabled": DEFAULT.enabled, "prefix_attention_schedule": DEFAULT.prefix_attention_schedule.value,
                                "max_guidance_weight": DEFAULT.max_guidance_weight,
                                "execution_horizon": DEFAULT.execution_horizon},
        "key_format": "<case>.<what>; see docs/rtc-lerobot.md",
    }
    t0 = _time.time()
    run_raw(out, meta)
    run_pipeline(out, meta)
    with open(out / "meta.json", "w") as f:
        json.dump(meta, f, indent=1)
    print(f"done in {_time.time() - t0:.0f}s -> {out}")


if __name__ == "__main__":
    main()
