"""Scripted demonstrations for training (Meta-World's own experts, ENV_POLICY_MAP).

Each episode: env.seed(SEED_BASE + i) then reset, so positions are random per episode and
reproducible; evaluation uses seeds from EVAL_SEED_BASE on (disjoint -> held-out positions).
With probability --noise-frac an episode executes the expert's action plus Gaussian noise
(--noise-std) while the recorded label stays the expert's clean action (DART-style: the
policy sees states slightly off the expert's path and how to recover). Only successful
episodes are kept; recording continues --tail steps after the first success so the last
chunks have real targets. Frames are rendered at --render and resized with openpi-client's
resize_with_pad to the model's --image-size exactly as `vla serve` does (same PIL bilinear),
so training sees the pixels the engine will feed the model.

  python tools/eval/collect.py --task push-v3 --episodes 200 --out /work/data/push.npz
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np

import mwenv

SEED_BASE = 0


def collect(task, episodes, out, render, image_size, noise_std, noise_frac, tail, max_steps, seed_base=SEED_BASE):
    from openpi_client import image_tools

    env = mwenv.Env(task, seed=seed_base, size=render)
    pol = mwenv.expert(task)
    rng = np.random.default_rng(seed_base + 12345)
    frames, states, actions, ep_index, kept, lens = [], [], [], [], 0, []
    t0 = time.time()
    tried = 0
    i = 0
    while kept < episodes:
        env.env.seed(seed_base + i)
        i += 1
        tried += 1
        obs = env.reset()
        noisy = rng.random() < noise_frac
        ep_f, ep_s, ep_a = [], [], []
        succ_at = None
        for t in range(max_steps):
            a = np.clip(pol.get_action(obs), -1, 1).astype(np.float32)
            img = env.render()
            ep_f.append(image_tools.resize_with_pad(img[None], image_size, image_size)[0])
            ep_s.append(mwenv.raw_state(obs))
            ep_a.append(a)
            ex = a + rng.normal(0, noise_std, size=a.shape).astype(np.float32) if noisy else a
            obs, _r, success, done, _ = env.step(ex)
            if success and succ_at is None:
                succ_at = t
            if (succ_at is not None and t >= succ_at + tail) or done:
                break
        if succ_at is None:
            continue
        frames += ep_f
        states += ep_s
        actions += ep_a
        ep_index += [kept] * len(ep_a)
        lens.append(len(ep_a))
        kept += 1
    env.close()
    np.savez_compressed(
        out,
        frames=np.stack(frames),
        state=np.stack(states),
        action=np.stack(actions),
        episode=np.asarray(ep_index, dtype=np.int32),
        task=np.asarray(task),
        prompt=np.asarray(env.prompt),
    )
    print(f"{task}: kept {kept}/{tried} episodes, {len(actions)} steps (mean len {np.mean(lens):.1f}), "
          f"{time.time() - t0:.0f} s -> {out}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="push-v3")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--out", required=True)
    ap.add_argument("--render", type=int, default=64)
    ap.add_argument("--image-size", type=int, default=56)
    ap.add_argument("--noise-std", type=float, default=0.1)
    ap.add_argument("--noise-frac", type=float, default=0.5)
    ap.add_argument("--tail", type=int, default=16)
    ap.add_argument("--max-steps", type=int, default=300)
    ap.add_argument("--seed-base", type=int, default=SEED_BASE)
    a = ap.parse_args()
    collect(a.task, a.episodes, a.out, a.render, a.image_size, a.noise_std, a.noise_frac, a.tail, a.max_steps, a.seed_base)


if __name__ == "__main__":
    main()
