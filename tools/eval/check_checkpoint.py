"""Check a trained checkpoint end to end against lerobot: for a few demo observations,
`vla infer` (the engine's full user path: PNG frame -> resize -> prompt with state bins ->
tokens -> model -> unnormalised actions) must give what lerobot's PI05Pytorch.sample_actions
gives on the same inputs and noise, unnormalised by the saved postprocessor; also prints how
far both are from the expert's chunk (a trained policy should be close).

  python tools/eval/check_checkpoint.py --model weights/mw-push-v3-s4 --data /work/data/push-v3.npz
  python tools/eval/check_checkpoint.py --model weights/libero-spatial-p50 --libero /work/data/libero_spatial
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1] / "tools/reference"))
import train  # noqa: E402
from pi05_ref import load_reference_model  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", help="Meta-World demos (tools/eval/collect.py)")
    ap.add_argument("--libero", help="a LIBERO demo folder (tools/libero/collect.py) instead of --data")
    ap.add_argument("--vla", default="/work/bin/vla")
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--atol", type=float, default=1e-3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    from PIL import Image
    from lerobot.configs import FeatureType
    from lerobot.processor import PolicyProcessorPipeline

    cfg = json.loads((Path(a.model) / "config.json").read_text())
    p, dmax, L = cfg["chunk_size"], cfg["max_action_dim"], cfg["tokenizer_max_length"]
    pre = PolicyProcessorPipeline.from_pretrained(a.model, config_filename="policy_preprocessor.json")
    post = PolicyProcessorPipeline.from_pretrained(a.model, config_filename="policy_postprocessor.json")
    norm, unnorm = pre.steps[1], post.steps[0]
    model = load_reference_model(a.model)
    model.eval()
    if a.libero:
        d, _ = train.load_libero([a.libero])
    else:  # the checkpoint's state width says whether it was trained on mwenv.state_features
        train.STATE_FEATURES = cfg["input_features"]["observation.state"]["shape"][0] == len(train.mwenv.FEATURE_NAMES)
        d, _ = train.load_data([a.data])
    cams = list(d["cameras"])
    rng = np.random.default_rng(0)
    idx = rng.choice(len(d["sample_row"]), a.n, replace=False)
    cidx = train.chunk_index(d["episode"], p)[d["sample_row"]]
    worst, err_exp = 0.0, []
    tmp = Path(tempfile.mkdtemp())
    for k, i in enumerate(idx):
        frames, prompt = [d["cameras"][c][i] for c in cams], str(d["prompt"][i])
        state = d["state"][i].astype(np.float32)  # the loaders give the policy's state (features included)
        noise = np.random.default_rng(k).standard_normal((p, dmax)).astype(np.float32)
        np.save(tmp / "noise.npy", noise)
        images = []
        for c, frame in zip(cams, frames):
            Image.fromarray(frame).save(tmp / f"{k}_{c}.png")
            images += ["--image", f"{c.removeprefix('observation.images.')}={tmp / f'{k}_{c}.png'}"]
        out = subprocess.run([a.vla, "infer", "--model", a.model, *images, "--state",
                              ",".join(f"{x:.9g}" for x in state), "--prompt", prompt, "--noise", str(tmp / "noise.npy"),
                              "--strategy", "static:1", "--json"], check=True, capture_output=True, text=True).stdout
        eng = np.asarray(json.loads(out)["actions"], dtype=np.float32)
        ns = norm._apply_transform(torch.from_numpy(state[None]), "observation.state", FeatureType.STATE).numpy()
        tokens, mask, full, _, _ = train.tokenize_all(ns, [prompt], L, Path(a.model) / "tokenizer.json")
        imgs = [torch.from_numpy(f).permute(2, 0, 1)[None].float() / 255.0 * 2 - 1 for f in frames]
        with torch.no_grad():
            act = model.sample_actions(imgs, [torch.ones(1, dtype=torch.bool)] * len(imgs), tokens, mask,
                                       noise=torch.from_numpy(noise)[None])
        ref = unnorm._apply_transform(act[0, :, : eng.shape[1]].float(), "action", FeatureType.ACTION, inverse=True).numpy()
        diff = float(np.abs(ref - eng).max())
        worst = max(worst, diff)
        exp = d["action"][cidx[i]]
        err_exp.append(float(np.abs(eng - exp).mean()))
        print(f"sample {i}: |engine - lerobot| max {diff:.2e}; mean |engine - expert chunk| {err_exp[-1]:.3f}; prompt {full[0]!r}")
    print(f"check_checkpoint: {'OK' if worst <= a.atol else 'FAIL'} max |engine - lerobot| {worst:.2e} (atol {a.atol}); "
          f"mean |engine - expert| {np.mean(err_exp):.3f}")
    sys.exit(0 if worst <= a.atol else 1)


if __name__ == "__main__":
    main()
