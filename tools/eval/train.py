"""Train a small π0.5-architecture policy on scripted Meta-World demos with lerobot 0.6.1's
own training objective (PI05Policy.forward -> PI05Pytorch.forward flow-matching loss), on CPU,
and save it in the lerobot checkpoint layout that `vla serve` reads:

  OUT/config.json                       lerobot's serialised PI05Config + "architecture"
  OUT/model.safetensors                 lerobot naming ("model." + PI05Pytorch names), f32
  OUT/policy_preprocessor.json (+ normalizer safetensors)     real QUANTILES stats of the demos
  OUT/policy_postprocessor.json (+ unnormalizer safetensors)
  OUT/tokenizer.json                    the small Gemma-style test tokenizer (one token per digit)
  OUT/train_recipe.json                 data, seed, steps, wall time, losses

The inputs are built the way the engine builds them at serve time, through lerobot's own
pieces: state -> NormalizerProcessorStep (loaded back from the saved files) ->
Pi05PrepareStateTokenizerProcessorStep (256 state bins in the prompt) -> transformers'
tokenizer on tokenizer.json (as lerobot's TokenizerProcessorStep calls it); frames were resized
by openpi-client's resize_with_pad at collection time (tools/eval/collect.py); actions are
normalised by the saved normaliser, so what the model predicts is unnormalised by the saved
postprocessor (in `vla serve` by the engine).

  OMP_NUM_THREADS=1 nice -n 15 python tools/eval/train.py --data /work/data/push-v3.npz --out /tmp/mw-push-v3
  (tools/eval/make_weights.sh has the commands that made the committed checkpoints)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools/reference"))

sys.path.insert(0, str(ROOT / "tools/eval"))
import mwenv  # noqa: E402
from pi05_ref import build_policy, config_to_json, make_pi05_config, save_safetensors_streaming  # noqa: E402

CAMERA = "observation.images.base_0_rgb"
STATE_FEATURES = True  # set from --raw-state
TOKENIZER = ROOT / "crates/preprocess/tests/fixtures/tokenizer.json"

# 8 heads: lerobot 0.6.1's joint prefix+suffix layer (compute_layer_complete, the training
# path) reshapes the attention output to 8 * head_dim, i.e. it hard-codes π0.5's 8 heads.
ARCH = {
    "vlm": dict(width=128, depth=4, mlp_dim=256, num_heads=8, num_kv_heads=1, head_dim=16, vocab_size=576),
    "expert": dict(width=96, depth=4, mlp_dim=192, num_heads=8, num_kv_heads=1, head_dim=16),
    "vision": dict(hidden_size=64, intermediate_size=128, num_hidden_layers=2, num_attention_heads=2,
                   patch_size=14, image_size=56),
}


def load_data(paths):
    """Meta-World demos (tools/eval/collect.py): a frame at every step, so every step is a sample.

    Returns the layout both loaders share: `cameras` {feature: uint8 (samples, H, W, 3)},
    `state` (samples, d) and `prompt` per sample, `sample_row` (samples,) the sample's row in
    `action` (rows, a) and `episode` (rows,), and `stats_state` (rows, d) for the statistics."""
    eps, base = [], 0
    out = {"frames": [], "state": [], "action": [], "episode": [], "prompt": []}
    for p in paths:
        d = np.load(p)
        n = len(d["action"])
        out["frames"].append(d["frames"])
        st = d["state"].astype(np.float32)
        out["state"].append(mwenv.state_features(st) if STATE_FEATURES else st)
        out["action"].append(d["action"].astype(np.float32))
        out["episode"].append(d["episode"] + base)
        out["prompt"] += [str(d["prompt"])] * n
        base += int(d["episode"].max()) + 1
        eps.append({"file": str(p), "task": str(d["task"]), "prompt": str(d["prompt"]),
                    "episodes": int(d["episode"].max()) + 1, "steps": n})
    for k in ("frames", "state", "action", "episode"):
        out[k] = np.concatenate(out[k])
    out["cameras"] = {CAMERA: out.pop("frames")}
    out["sample_row"] = np.arange(len(out["action"]))
    out["stats_state"] = out["state"]
    return out, eps


LIBERO_CAMERAS = ("observation.images.base_0_rgb", "observation.images.left_wrist_0_rgb")


def load_libero(dirs):
    """LIBERO demos (tools/libero/collect.py, one file per task and initial state): frames every
    few steps, so the samples are the rendered steps; the agent-view camera is base_0_rgb and the
    wrist camera left_wrist_0_rgb, where openpi's LiberoInputs puts them; the raw 8-d state."""
    files = sorted(f for d in dirs for f in Path(d).glob("task*_state*.npz"))
    if not files:
        raise SystemExit(f"no task*_state*.npz in {dirs}")
    out = {"base": [], "wrist": [], "state": [], "action": [], "episode": [], "prompt": [], "sample_row": [],
           "stats_state": []}
    rows, per_task = 0, {}
    for e, f in enumerate(files):
        d = np.load(f)
        ft = d["frame_t"].astype(np.int64)
        st = d["state"].astype(np.float32)
        out["base"].append(d["base"])
        out["wrist"].append(d["wrist"])
        out["state"].append(st[ft])
        out["stats_state"].append(st)
        out["action"].append(d["action"].astype(np.float32))
        out["episode"].append(np.full(len(st), e))
        out["sample_row"].append(rows + ft)
        out["prompt"] += [str(d["prompt"])] * len(ft)
        rows += len(st)
        t = per_task.setdefault(int(d["task"]), {"prompt": str(d["prompt"]), "initial_states": [], "samples": 0})
        t["initial_states"].append(int(d["init_state"]))
        t["samples"] += len(ft)
    for k in ("base", "wrist", "state", "action", "episode", "sample_row", "stats_state"):
        out[k] = np.concatenate(out[k])
    out["cameras"] = dict(zip(LIBERO_CAMERAS, (out.pop("base"), out.pop("wrist"))))
    sources = [{"dirs": [str(d) for d in dirs], "files": len(files), "tasks": per_task}]
    return out, sources


def stats_of(x):
    f = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    return {"mean": f(x.mean(0)), "std": f(x.std(0)), "min": f(x.min(0)), "max": f(x.max(0)),
            "q01": f(np.quantile(x, 0.01, axis=0)), "q99": f(np.quantile(x, 0.99, axis=0))}


def save_processors(out: Path, state_dim, action_dim, image_size, st, cameras=(CAMERA,)):
    """lerobot's own normaliser pipelines with the demos' stats (same as make_demo.py does)."""
    from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.processor import (AddBatchDimensionProcessorStep, NormalizerProcessorStep,
                                   PolicyProcessorPipeline, UnnormalizerProcessorStep)

    features = {
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(state_dim,)),
        **{c: PolicyFeature(type=FeatureType.VISUAL, shape=(3, image_size, image_size)) for c in cameras},
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,)),
    }
    norm_map = {FeatureType.STATE: NormalizationMode.QUANTILES, FeatureType.ACTION: NormalizationMode.QUANTILES,
                FeatureType.VISUAL: NormalizationMode.IDENTITY}
    pre = PolicyProcessorPipeline(
        steps=[AddBatchDimensionProcessorStep(), NormalizerProcessorStep(features=features, norm_map=norm_map, stats=st)],
        name="policy_preprocessor")
    post = PolicyProcessorPipeline(
        steps=[UnnormalizerProcessorStep(features={"action": features["action"]}, norm_map=norm_map, stats=st)],
        name="policy_postprocessor")
    pre.save_pretrained(out)
    post.save_pretrained(out)
    pre = PolicyProcessorPipeline.from_pretrained(out, config_filename="policy_preprocessor.json")
    post = PolicyProcessorPipeline.from_pretrained(out, config_filename="policy_postprocessor.json")
    return pre.steps[1], post.steps[0]


def tokenize_all(norm_states: np.ndarray, prompts: list[str], max_len: int, tokenizer=None):
    from lerobot.lerobot_types import TransitionKey
    from lerobot.policies.pi05.processor_pi05 import Pi05PrepareStateTokenizerProcessorStep
    from transformers import PreTrainedTokenizerFast

    tok = PreTrainedTokenizerFast(tokenizer_file=str(tokenizer or TOKENIZER), pad_token="<pad>", bos_token="<bos>",
                                  eos_token="<eos>", unk_token="<unk>")
    step = Pi05PrepareStateTokenizerProcessorStep()
    tr = {TransitionKey.OBSERVATION: {"observation.state": torch.from_numpy(norm_states)},
          TransitionKey.COMPLEMENTARY_DATA: {"task": list(prompts)}}
    full = step(tr)[TransitionKey.COMPLEMENTARY_DATA]["task"]
    enc = tok(full, max_length=max_len, truncation=True, padding="max_length", padding_side="right",
              return_tensors="pt")
    lengths = enc["attention_mask"].sum(1)
    longest = max(len(x) for x in tok(full, padding=False, truncation=False)["input_ids"])
    return enc["input_ids"], enc["attention_mask"].to(torch.bool), full, longest, lengths


def ordinal_init_(policy, tokenizer_path, seed, amplitude=0.05):
    """Initialise the embeddings of the state-bin tokens "▁0".."▁255" (when the tokenizer has
    them as single tokens) with sin/cos features of the bin, so that neighbouring bins start
    close and low frequencies give the value almost linearly. Only the initial value changes;
    the rows train like every other parameter."""
    from tokenizers import Tokenizer

    tok = Tokenizer.from_file(str(tokenizer_path))
    ids = [tok.token_to_id(f"▁{n}") for n in range(256)]
    if any(i is None for i in ids):
        raise SystemExit("--ordinal-init needs a tokenizer with one token per state bin")
    emb = policy.model.paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight
    width = emb.shape[1]
    k = width // 2
    freqs = np.geomspace(0.25, 32.0, k)  # cycles over the 256 bins
    n = np.arange(256)[:, None] / 256.0
    feat = np.concatenate([np.sin(2 * np.pi * freqs * n), np.cos(2 * np.pi * freqs * n)], axis=1)[:, :width]
    g = np.random.default_rng(seed)
    feat = amplitude * feat + 0.1 * amplitude * g.standard_normal(feat.shape)
    with torch.no_grad():
        emb[torch.tensor(ids)] = torch.from_numpy(feat).to(emb.dtype)


def chunk_index(episode: np.ndarray, p: int) -> np.ndarray:
    """idx[t, j] = t + j, clamped to the episode's last step (lerobot pads a chunk that runs past
    the episode end with the boundary frame; PI05 trains on those targets too)."""
    n = len(episode)
    last = np.zeros(n, dtype=np.int64)
    for e in np.unique(episode):
        w = np.nonzero(episode == e)[0]
        last[w] = w[-1]
    idx = np.arange(n)[:, None] + np.arange(p)[None, :]
    return np.minimum(idx, last[:, None])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", nargs="+", help="Meta-World demos (tools/eval/collect.py)")
    ap.add_argument("--libero", nargs="+", help="LIBERO demo folders (tools/libero/collect.py) instead of --data")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tokenizer", type=Path, default=TOKENIZER, help="tokenizer.json (copied into the checkpoint)")
    ap.add_argument("--init-from", type=Path, default=None, help="continue from this checkpoint's weights")
    ap.add_argument("--raw-state", action="store_true", help="absolute 10-d state instead of mwenv.state_features")
    ap.add_argument("--ordinal-init", action="store_true", help="sin/cos init of the state-bin token embeddings")
    ap.add_argument("--tokens", type=int, default=64, help="tokenizer_max_length")
    ap.add_argument("--inference-steps", type=int, default=10)
    ap.add_argument("--arch", default=None, help="JSON merged into the default architecture")
    ap.add_argument("--max-minutes", type=float, default=1e9, help="stop early (and save) after this wall time")
    ap.add_argument("--save-every", type=int, default=1000)
    args = ap.parse_args()
    global STATE_FEATURES
    STATE_FEATURES = not args.raw_state
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    t0 = time.time()

    arch = json.loads(json.dumps(ARCH))
    if args.arch:
        for part, vals in json.loads(args.arch).items():
            arch[part].update(vals)
    from tokenizers import Tokenizer

    vocab = Tokenizer.from_file(str(args.tokenizer)).get_vocab_size()
    if vocab > arch["vlm"]["vocab_size"]:
        raise SystemExit(f"tokenizer has {vocab} tokens > vocab_size {arch['vlm']['vocab_size']}")
    if bool(args.data) == bool(args.libero):
        raise SystemExit("give --data (Meta-World) or --libero (LIBERO), one of them")
    data, sources = load_libero(args.libero) if args.libero else load_data(args.data)
    n, state_dim = data["state"].shape
    action_dim = data["action"].shape[1]
    cameras = list(data["cameras"])
    image_size = data["cameras"][cameras[0]].shape[1]
    assert image_size == arch["vision"]["image_size"], (image_size, arch["vision"]["image_size"])
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    st = {"observation.state": stats_of(data["stats_state"]), "action": stats_of(data["action"])}
    norm, _unnorm = save_processors(out, state_dim, action_dim, image_size, st, cameras)
    from lerobot.configs import FeatureType
    nstate = norm._apply_transform(torch.from_numpy(data["state"]), "observation.state", FeatureType.STATE)
    naction = norm._apply_transform(torch.from_numpy(data["action"]), "action", FeatureType.ACTION)
    tokens, tmask, full, longest, _ = tokenize_all(nstate.numpy(), data["prompt"], args.tokens, args.tokenizer)
    if longest > args.tokens:
        raise SystemExit(f"prompts need {longest} tokens > --tokens {args.tokens}")
    print(f"{n} samples, state {state_dim}, action {action_dim}, longest prompt {longest} tokens; e.g. {full[0]!r}",
          flush=True)
    cidx = torch.from_numpy(chunk_index(data["episode"], args.chunk)[data["sample_row"]])
    frames = {c: torch.from_numpy(f).permute(0, 3, 1, 2).contiguous() for c, f in data["cameras"].items()}  # uint8 N,3,H,W

    config = make_pi05_config(n_cameras=len(cameras), image_size=image_size, chunk_size=args.chunk, max_action_dim=32,
                              max_state_dim=32, num_inference_steps=args.inference_steps,
                              tokenizer_max_length=args.tokens, state_dim=state_dim, action_dim=action_dim)
    policy = build_policy(config, arch)
    if args.init_from:
        from safetensors.torch import load_file

        sd = load_file(str(Path(args.init_from) / "model.safetensors"))
        missing, unexpected = policy.load_state_dict(sd, strict=False)
        missing = [k for k in missing if k not in sd]
        tied = {"model.paligemma_with_expert.paligemma.lm_head.weight"}
        if unexpected or set(missing) - tied:
            raise SystemExit(f"--init-from mismatch: missing {missing[:5]} unexpected {unexpected[:5]}")
        print(f"initialised from {args.init_from}", flush=True)
    elif args.ordinal_init:
        ordinal_init_(policy, args.tokenizer, args.seed)
    policy.train()
    n_params = sum(p.numel() for p in policy.parameters())
    print(f"model: {n_params:,} parameters", flush=True)
    opt = torch.optim.AdamW(policy.parameters(), lr=args.lr, betas=(0.9, 0.95), weight_decay=0.01)

    def lr_at(s):
        if s < args.warmup:
            return args.lr * (s + 1) / args.warmup
        frac = (s - args.warmup) / max(1, args.steps - args.warmup)
        return args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, frac))))

    from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

    g = torch.Generator().manual_seed(args.seed)
    losses, log = [], []
    step = 0

    def save(tag):
        cfg_json = config_to_json(config, arch)
        (out / "config.json").write_text(json.dumps(cfg_json, indent=4) + "\n")
        from safetensors.torch import _remove_duplicate_names

        sd = policy.state_dict()
        drop = {x for names in _remove_duplicate_names(sd).values() for x in names}
        save_safetensors_streaming(out / "model.safetensors", [(k, v) for k, v in sd.items() if k not in drop],
                                   torch.float32)
        shutil.copy(args.tokenizer, out / "tokenizer.json")
        recipe = {
            "data": sources, "samples": n, "seed": args.seed, "steps_done": step, "steps_planned": args.steps,
            "batch": args.batch, "lr": args.lr, "warmup": args.warmup, "schedule": "linear warmup, cosine to 5%",
            "optimizer": "AdamW betas (0.9, 0.95) wd 0.01", "chunk": args.chunk, "tokens": args.tokens, "tokenizer": str(args.tokenizer), "ordinal_init": args.ordinal_init, "init_from": str(args.init_from) if args.init_from else None,
            "state": "raw" if args.raw_state or args.libero else "mwenv.state_features (13-d, relative)",
            "cameras": cameras,
            "architecture": arch, "parameters": n_params, "wall_s": round(time.time() - t0, 1),
            "torch_threads": torch.get_num_threads(), "loss_log": log, "saved_as": tag,
            "objective": "lerobot 0.6.1 PI05Policy.forward (PI05Pytorch.forward flow-matching MSE, action dims only)",
            "command": " ".join(sys.argv),
        }
        (out / "train_recipe.json").write_text(json.dumps(recipe, indent=1) + "\n")

    while step < args.steps:
        for grp in opt.param_groups:
            grp["lr"] = lr_at(step)
        b = torch.randint(0, n, (args.batch,), generator=g)
        batch = {
            **{c: f[b].to(torch.float32) / 255.0 for c, f in frames.items()},
            OBS_LANGUAGE_TOKENS: tokens[b],
            OBS_LANGUAGE_ATTENTION_MASK: tmask[b],
            "action": naction[cidx[b]],
        }
        loss, _ = policy.forward(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        opt.step()
        losses.append(loss.item())
        step += 1
        if step % 100 == 0 or step == 1:
            m = float(np.mean(losses[-100:]))
            el = time.time() - t0
            log.append({"step": step, "loss": round(m, 5), "wall_s": round(el, 1)})
            print(f"step {step} loss {m:.4f} lr {lr_at(step):.2e} {el:.0f}s", flush=True)
        if step % args.save_every == 0:
            save(f"step {step}")
        if (time.time() - t0) / 60 > args.max_minutes:
            print(f"stopping at step {step}: --max-minutes reached", flush=True)
            break
    policy.eval()
    save(f"final step {step}")
    print(f"saved {out} after {step} steps, {time.time() - t0:.0f}s", flush=True)


if __name__ == "__main__":
    main()
