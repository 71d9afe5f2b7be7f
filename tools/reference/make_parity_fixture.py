#!/usr/bin/env python
"""Build a random-weight PI05 checkpoint + lerobot reference outputs for parity tests.

Output layout (OUT = --out, default tests/fixtures/<name>):
    OUT/checkpoint/config.json        lerobot PI05Config serialisation + "architecture"
    OUT/checkpoint/model.safetensors  tensor names as lerobot's PI05Policy.save_pretrained writes them
                                      ("model." + PI05Pytorch.state_dict() name; --strip-model-prefix
                                      drops the "model." like openpi's PyTorch conversion)
    OUT/reference.safetensors         inputs + raw sample_actions output + expert attention probs
    OUT/meta.json                     seed, sizes, versions, attention stats, command line

See tools/reference/README.md.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import platform
import shlex
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

import pi05_ref  # noqa: E402
from pi05_ref import (  # noqa: E402
    FULL_ARCHITECTURE,
    build_policy,
    config_to_json,
    load_reference_model,
    make_pi05_config,
    save_safetensors_streaming,
)

REPO_ROOT = Path(__file__).resolve().parents[2]

TINY_ARCHITECTURE = {
    "vlm": dict(width=64, depth=2, mlp_dim=128, num_heads=4, num_kv_heads=1, head_dim=16, vocab_size=512),
    "expert": dict(width=48, depth=2, mlp_dim=96, num_heads=4, num_kv_heads=1, head_dim=16),
    "vision": dict(
        hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2, patch_size=14, image_size=28
    ),
}


def deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


# ----------------------------------------------------------------------------------------------
# Weight randomisation
# ----------------------------------------------------------------------------------------------


@torch.no_grad()
def randomize_(model: torch.nn.Module, seed: int, qk_gain: float, round_bf16: bool) -> dict:
    """Overwrite EVERY parameter of PI05Pytorch in place with seeded random values.

    Linear/conv weights: N(0, 1/fan_in) (q/k projections: gain `qk_gain` each, so attention logits
    have std ~qk_gain^2 and softmax is far from uniform). Biases N(0, 0.1^2). Gemma RMSNorm
    weights (used as 1+w) N(0, 0.2^2); SigLIP LayerNorm weight 1+N(0, 0.2^2), bias N(0, 0.1^2).
    AdaRMS `dense` (lerobot zero-inits it): weight N(0, 1/fan_in), bias N(0, 0.2^2).
    Token embedding N(0, 1/width) (lerobot's embedding multiplies by sqrt(width)); the PaliGemma
    lm_head (unused for actions) is set equal to the embedding, like a real tied PaliGemma.
    round_bf16: round every value to bf16 (kept as f32 tensors).
    """
    g = torch.Generator().manual_seed(seed)
    stats = {}
    lm_head_name = "paligemma_with_expert.paligemma.lm_head.weight"
    embed_name = "paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight"
    for name, p in model.named_parameters():
        if name == lm_head_name:
            continue  # copied from the embedding below
        leaf = name.rsplit(".", 1)[-1]
        if name == embed_name:
            p.normal_(0.0, 1.0 / math.sqrt(p.shape[1]), generator=g)
            kind = "embed"
        elif ".dense." in name:  # adaRMS modulation (scale, shift, gate)
            if leaf == "weight":
                p.normal_(0.0, 1.0 / math.sqrt(p.shape[1]), generator=g)
            else:
                p.normal_(0.0, 0.2, generator=g)
            kind = "adarms"
        elif p.ndim == 1 and ("layernorm" in name or name.endswith("norm.weight")) and "vision_tower" not in name:
            p.normal_(0.0, 0.2, generator=g)  # Gemma RMSNorm: scale is (1 + w)
            kind = "rmsnorm"
        elif p.ndim == 1 and ("layer_norm" in name or "post_layernorm" in name):
            if leaf == "weight":
                p.normal_(0.0, 0.2, generator=g).add_(1.0)
            else:
                p.normal_(0.0, 0.1, generator=g)
            kind = "layernorm"
        elif name.endswith("position_embedding.weight"):
            p.normal_(0.0, 1.0, generator=g)
            kind = "posemb"
        elif p.ndim == 1:
            p.normal_(0.0, 0.1, generator=g)
            kind = "bias"
        else:
            fan_in = p[0].numel()
            gain = qk_gain if (leaf == "weight" and (".q_proj." in name or ".k_proj." in name)) else 1.0
            p.normal_(0.0, gain / math.sqrt(fan_in), generator=g)
            kind = "weight"
        if round_bf16:
            p.copy_(p.to(torch.bfloat16).to(p.dtype))
        stats[kind] = stats.get(kind, 0) + 1
    params = dict(model.named_parameters())
    if lm_head_name in params:
        params[lm_head_name].copy_(params[embed_name])
        stats["lm_head=embed"] = 1
    return stats


# ----------------------------------------------------------------------------------------------
# Attention capture
# ----------------------------------------------------------------------------------------------


class ExpertAttentionCapture:
    """Record post-softmax attention probabilities of the action expert's layers.

    GemmaAttention.forward resolves its attention function at call time via
    ALL_ATTENTION_FUNCTIONS.get_interface(config._attn_implementation, eager_attention_forward),
    and for "eager" returns the *module global* `eager_attention_forward` of modeling_gemma,
    looked up at call time -> replacing that module attribute is picked up (asserted by
    `calls > 0` after the run). lerobot sets the expert's _attn_implementation to "eager" in
    denoise_step.
    """

    def __init__(self, model, capture_steps: set[int] | None):
        from transformers.models.gemma import modeling_gemma

        self.mg = modeling_gemma
        layers = model.paligemma_with_expert.gemma_expert.model.layers
        self.layer_of = {id(layer.self_attn): i for i, layer in enumerate(layers)}
        self.n_layers = len(layers)
        self.capture_steps = capture_steps  # None = all
        self.calls = 0
        self.records: dict[int, dict[int, torch.Tensor]] = {}

    def __enter__(self):
        self.orig = self.mg.eager_attention_forward
        orig = self.orig

        def wrapped(module, query, key, value, attention_mask, scaling, dropout=0.0, **kwargs):
            out, weights = orig(module, query, key, value, attention_mask, scaling, dropout=dropout, **kwargs)
            li = self.layer_of.get(id(module))
            if li is not None:
                step = self.calls // self.n_layers
                assert self.calls % self.n_layers == li, "expert layers called out of order"
                self.calls += 1
                if self.capture_steps is None or step in self.capture_steps:
                    self.records.setdefault(step, {})[li] = weights.detach().to(torch.float32).clone()
            return out, weights

        self.mg.eager_attention_forward = wrapped
        return self

    def __exit__(self, *exc):
        self.mg.eager_attention_forward = self.orig

    def stacked(self) -> torch.Tensor:
        """(steps, layers, heads, chunk, keys) for batch 0."""
        steps = sorted(self.records)
        return torch.stack(
            [torch.stack([self.records[s][li][0] for li in range(self.n_layers)]) for s in steps]
        ), steps


# ----------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------


def make_inputs(config, n_cameras, masked_slots, valid_tokens, vocab, seed):
    g = torch.Generator().manual_seed(seed + 1_000_003)
    h, w = config.image_resolution
    images, img_masks = [], []
    for i in range(n_cameras):
        img = torch.rand((1, 3, h, w), generator=g, dtype=torch.float32) * 2.0 - 1.0
        if i in masked_slots:
            img = torch.full_like(img, -1.0)  # lerobot fills missing cameras with -1 and mask False
            img_masks.append(torch.zeros(1, dtype=torch.bool))
        else:
            img_masks.append(torch.ones(1, dtype=torch.bool))
        images.append(img)
    T = config.tokenizer_max_length
    tokens = torch.zeros((1, T), dtype=torch.long)
    tokens[0, :valid_tokens] = torch.randint(0, vocab, (valid_tokens,), generator=g)
    token_mask = torch.zeros((1, T), dtype=torch.bool)
    token_mask[0, :valid_tokens] = True
    noise = torch.randn((1, config.chunk_size, config.max_action_dim), generator=g, dtype=torch.float32)
    return images, img_masks, tokens, token_mask, noise


def run_sample(model, images, img_masks, tokens, token_mask, noise, steps):
    with torch.no_grad():
        return model.sample_actions(
            [im.clone() for im in images],
            [m.clone() for m in img_masks],
            tokens.clone(),
            token_mask.clone(),
            noise=noise.clone(),
            num_steps=steps,
        )


# ----------------------------------------------------------------------------------------------


def parse_capture_steps(s: str, steps: int) -> set[int] | None:
    if s == "all":
        return None
    if s == "none":
        return set()
    out = {int(x) for x in s.split(",") if x.strip()}
    bad = [x for x in out if not 0 <= x < steps]
    if bad:
        raise SystemExit(f"--capture-steps out of range: {bad}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--name", required=True)
    ap.add_argument("--out", help="output dir (default tests/fixtures/<name>)")
    ap.add_argument("--preset", choices=["tiny", "full"], default="tiny")
    ap.add_argument("--arch", default="{}", help="JSON deep-merged over the preset architecture")
    ap.add_argument("--dtype", choices=["f32", "bf16"], default="f32", help="stored weight dtype")
    ap.add_argument("--strip-model-prefix", action="store_true", help="openpi naming (no leading 'model.')")
    ap.add_argument(
        "--tied-embedding",
        action="store_true",
        help="tie lm_head to embed_tokens (as PaliGemma, lerobot <= 0.4.4 and openpi's conversions have "
        "them) and save with lerobot's own PI05Policy.save_pretrained (safetensors.torch.save_model keeps "
        "one name of the shared tensor); config.json is lerobot's, plus \"architecture\"",
    )
    ap.add_argument("--cameras", type=int, default=1)
    ap.add_argument("--masked-slots", default="", help="comma list of camera slots that are masked off")
    ap.add_argument("--tokens", type=int, default=12, help="token slots = tokenizer_max_length")
    ap.add_argument("--valid-tokens", type=int, default=8)
    ap.add_argument("--chunk", type=int, default=10)
    ap.add_argument("--max-action-dim", type=int, default=32)
    ap.add_argument("--max-state-dim", type=int, default=32)
    ap.add_argument("--steps", type=int, default=10, help="num_inference_steps (also used for sampling)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--qk-gain", type=float, default=1.5)
    ap.add_argument("--capture-steps", default="all", help="'all', 'none' or comma list of step indices")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    ap.add_argument("--skip-capture-check", action="store_true", help="skip the run-without-capture check")
    ap.add_argument("--low-mem", action="store_true", help="build under bf16 default dtype (auto for --preset full)")
    ap.add_argument("--skip-reload-check", action="store_true", help="skip reload + rerun check")
    ap.add_argument("--inputs-only", action="store_true",
                    help="write the checkpoint and the inputs (no reference run): enough for `vla bench`; with "
                    "--dtype bf16 the model is never cast to f32 (about half the peak memory)")
    args = ap.parse_args(argv)

    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.time()
    arch = deep_merge(TINY_ARCHITECTURE if args.preset == "tiny" else FULL_ARCHITECTURE, json.loads(args.arch))
    masked = {int(x) for x in args.masked_slots.split(",") if x.strip()}
    out = Path(args.out) if args.out else REPO_ROOT / "tests" / "fixtures" / args.name
    ckpt = out / "checkpoint"
    ckpt.mkdir(parents=True, exist_ok=True)

    config = make_pi05_config(
        n_cameras=args.cameras,
        image_size=arch["vision"]["image_size"],
        chunk_size=args.chunk,
        max_action_dim=args.max_action_dim,
        max_state_dim=args.max_state_dim,
        num_inference_steps=args.steps,
        tokenizer_max_length=args.tokens,
        # With no reference run the bf16 weights need no f32 copy: lerobot's precision step
        # then keeps the model in bf16 (about half the memory). The engine ignores this field.
        dtype="bfloat16" if args.inputs_only and args.dtype == "bf16" else "float32",
    )
    print(f"[{time.time() - t0:6.1f}s] building PI05Policy {json.dumps(arch)}", flush=True)
    low_mem = args.low_mem or args.preset == "full"
    policy = build_policy(config, arch, low_mem=low_mem)
    model = policy.model
    stats = randomize_(model, args.seed, args.qk_gain, round_bf16=(args.dtype == "bf16"))
    n_params = sum(p.numel() for p in model.parameters())
    print(f"[{time.time() - t0:6.1f}s] randomized {n_params:,} params: {stats}", flush=True)

    if args.tied_embedding:
        assert args.dtype == "f32" and not args.strip_model_prefix, "--tied-embedding saves f32, lerobot naming"
        save_tied_with_lerobot(policy, ckpt, arch)
    else:
        save_like_lerobot(policy, config, arch, ckpt, args)
    print(f"[{time.time() - t0:6.1f}s] wrote {ckpt}", flush=True)
    _after_save(args, arch, config, policy, model, masked, out, ckpt, t0, n_params, low_mem, argv)


def save_tied_with_lerobot(policy, ckpt: Path, arch: dict) -> None:
    """The producer's own save path on a tied embedding: PI05Policy.save_pretrained."""
    pg = policy.model.paligemma_with_expert.paligemma
    pg.lm_head.weight = pg.model.language_model.embed_tokens.weight
    policy.save_pretrained(ckpt)
    cfg_path = ckpt / "config.json"
    cfg_json = json.loads(cfg_path.read_text())
    cfg_json["architecture"] = arch
    cfg_path.write_text(json.dumps(cfg_json, indent=4))
    from safetensors import safe_open

    with safe_open(str(ckpt / "model.safetensors"), framework="pt") as f:
        names = set(f.keys())
    embed = "model.paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight"
    lm_head = "model.paligemma_with_expert.paligemma.lm_head.weight"
    print(f"save_pretrained kept lm_head: {lm_head in names}, embed_tokens: {embed in names}", flush=True)
    assert lm_head in names and embed not in names, "expected save_model to keep only lm_head"


def save_like_lerobot(policy, config, arch: dict, ckpt: Path, args) -> None:
    # lerobot naming; same dedup of shared tensors as safetensors.save_model
    cfg_json = config_to_json(config, arch)
    with open(ckpt / "config.json", "w") as f:
        json.dump(cfg_json, f, indent=4)
    from safetensors.torch import _remove_duplicate_names

    sd = policy.state_dict()  # "model." + PI05Pytorch.state_dict() names
    to_remove = _remove_duplicate_names(sd)
    drop = {n for names in to_remove.values() for n in names}
    named = [(k, v) for k, v in sd.items() if k not in drop]
    if args.strip_model_prefix:
        named = [(k[len("model.") :], v) for k, v in named]
    save_safetensors_streaming(
        ckpt / "model.safetensors", named, torch.bfloat16 if args.dtype == "bf16" else torch.float32
    )
    del sd, named
    print(f"dropped shared: {sorted(drop)}", flush=True)


def _after_save(args, arch, config, policy, model, masked, out, ckpt, t0, n_params, low_mem, argv):
    # --- inputs & reference run
    vocab = arch["vlm"]["vocab_size"]
    images, img_masks, tokens, token_mask, noise = make_inputs(
        config, args.cameras, masked, args.valid_tokens, vocab, args.seed
    )
    if args.inputs_only:
        ref = {f"image{i}": im.contiguous() for i, im in enumerate(images)}
        ref.update({f"image_mask{i}": m.to(torch.uint8) for i, m in enumerate(img_masks)})
        ref.update({"tokens": tokens.contiguous(), "token_mask": token_mask.to(torch.uint8), "noise": noise.contiguous()})
        from safetensors.torch import save_file

        save_file(ref, str(out / "reference.safetensors"))
        print(f"[{time.time() - t0:6.1f}s] wrote the inputs only (--inputs-only): {out / 'reference.safetensors'}")
        return
    capture_steps = parse_capture_steps(args.capture_steps, args.steps)
    cap = ExpertAttentionCapture(model, capture_steps)
    t_run = time.time()
    with cap:
        actions = run_sample(model, images, img_masks, tokens, token_mask, noise, args.steps)
    t_run = time.time() - t_run
    assert cap.calls == args.steps * cap.n_layers, f"capture saw {cap.calls} expert attention calls"
    print(f"[{time.time() - t0:6.1f}s] sample_actions with capture: {t_run:.2f}s", flush=True)
    if not args.skip_capture_check:
        plain = run_sample(model, images, img_masks, tokens, token_mask, noise, args.steps)
        assert torch.equal(plain, actions), "attention capture changed the actions"
        print("capture check: actions identical with/without capture", flush=True)

    assert torch.isfinite(actions).all(), "non-finite actions"
    attention = None
    att_stats = {}
    if cap.records:
        attention, captured_steps = cap.stacked()
        assert torch.isfinite(attention).all()
        n_img = sum(1 for _ in images) * (arch["vision"]["image_size"] // arch["vision"]["patch_size"]) ** 2
        prefix_len = n_img + args.tokens
        assert attention.shape[-1] == prefix_len + args.chunk, attention.shape
        row_max = attention.amax(dim=-1)  # (steps, layers, heads, chunk)
        att_stats = {
            "captured_steps": captured_steps,
            "max_weight_per_layer": [round(float(x), 4) for x in row_max.amax(dim=(0, 2, 3))],
            "mean_row_max_per_layer": [round(float(x), 4) for x in row_max.mean(dim=(0, 2, 3))],
            "max_weight": float(row_max.max()),
        }
        for li in range(attention.shape[1]):
            print(
                f"  expert layer {li}: max attention weight {att_stats['max_weight_per_layer'][li]:.3f}, "
                f"mean per-query max {att_stats['mean_row_max_per_layer'][li]:.3f}"
            )
        # Masked keys must get exactly zero probability.
        key_valid = torch.cat(
            [m[:, None].expand(1, n_img // len(images)) for m in img_masks] + [token_mask, torch.ones(1, args.chunk, dtype=torch.bool)],
            dim=1,
        )[0]
        assert float(attention[..., ~key_valid].abs().max() if (~key_valid).any() else 0.0) == 0.0
    a_abs = actions.abs()
    print(
        f"actions: shape {tuple(actions.shape)} |a| mean {float(a_abs.mean()):.3f} max {float(a_abs.max()):.3f} "
        f"min {float(a_abs.min()):.4f}"
    )

    ref = {}
    for i, (im, m) in enumerate(zip(images, img_masks, strict=True)):
        ref[f"image{i}"] = im.contiguous()
        ref[f"image_mask{i}"] = m.to(torch.uint8)
    ref["tokens"] = tokens.contiguous()
    ref["token_mask"] = token_mask.to(torch.uint8)
    ref["noise"] = noise.contiguous()
    ref["actions"] = actions.to(torch.float32).contiguous()
    if attention is not None:
        ref["attention"] = attention.contiguous()
    from safetensors.torch import save_file

    save_file(ref, str(out / "reference.safetensors"))

    # --- reload through the loader and reproduce exactly
    reload_ok = None
    if not args.skip_reload_check:
        del policy, model, cap
        re_model = load_reference_model(ckpt, dtype="float32", low_mem=low_mem)
        again = run_sample(re_model, images, img_masks, tokens, token_mask, noise, args.steps)
        reload_ok = bool(torch.equal(again, actions))
        assert reload_ok, f"reloaded model differs: max abs {float((again - actions).abs().max())}"
        print("reload check: load_reference_model + sample_actions reproduces saved actions exactly")

    import lerobot
    import transformers

    meta = {
        "name": args.name,
        "seed": args.seed,
        "qk_gain": args.qk_gain,
        "weights_dtype": args.dtype,
        "reference_compute_dtype": "float32",
        "strip_model_prefix": args.strip_model_prefix,
        "tied_embedding_saved_by_lerobot": args.tied_embedding,
        "architecture": arch,
        "n_params": n_params,
        "cameras": args.cameras,
        "masked_slots": sorted(masked),
        "token_slots": args.tokens,
        "valid_tokens": args.valid_tokens,
        "chunk_size": args.chunk,
        "max_action_dim": args.max_action_dim,
        "num_steps": args.steps,
        "attention_layout": "(steps, expert_layers, heads, chunk, keys); keys = every image slot's "
        "tokens (incl. masked), every token slot (incl. padding), then the chunk's action tokens",
        "attention": att_stats,
        "actions_abs_mean": float(a_abs.mean()),
        "actions_abs_max": float(a_abs.max()),
        "sample_actions_seconds": round(t_run, 3),
        "torch_threads": torch.get_num_threads(),
        "reload_check": reload_ok,
        "versions": {
            "lerobot": getattr(lerobot, "__version__", "?"),
            "torch": torch.__version__,
            "transformers": transformers.__version__,
            "python": platform.python_version(),
        },
        "command": "python tools/reference/make_parity_fixture.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:])),
    }
    with open(out / "meta.json", "w") as f:
        json.dump(meta, f, indent=2)
    for p in sorted(out.rglob("*")):
        if p.is_file():
            print(f"  {p.stat().st_size:>12,d}  {p}")
    print(f"[{time.time() - t0:6.1f}s] done")


if __name__ == "__main__":
    main()
