"""Fixtures from the real lerobot 0.6.1 code (needs the lerobot[pi]==0.6.1 venv):

1. Normalisation: builds lerobot NormalizerProcessorStep / UnnormalizerProcessorStep
   pipelines, saves them with lerobot's own save_pretrained (so the
   policy_preprocessor.json / policy_postprocessor.json + *.safetensors files are
   byte-for-byte what a lerobot checkpoint ships), reloads them with
   from_pretrained and records what they output for a few states / action chunks.
2. openpi norm_stats.json: openpi itself is not installable here, so the expected
   values are computed with numpy following openpi's transforms.Normalize /
   Unnormalize (quantile: (x-q01)/(q99-q01+1e-6)*2-1, float64 math on float32 x).
3. Prompts: the real Pi05PrepareStateTokenizerProcessorStep + transformers'
   fast tokenizer on tests/fixtures/tokenizer.json called exactly as lerobot's
   TokenizerProcessorStep calls it; must equal prompts.json from make_fixtures.py.

Run: /work/venv/ref/bin/python tools/preprocess/make_lerobot_fixtures.py
"""
import json
import shutil
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.policies.pi05.processor_pi05 import Pi05PrepareStateTokenizerProcessorStep
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    NormalizerProcessorStep,
    PolicyProcessorPipeline,
    UnnormalizerProcessorStep,
)

FIX = Path(__file__).resolve().parents[2] / "crates/preprocess/tests/fixtures"
STATE_DIM, ACTION_DIM, MODEL_DIM, HORIZON = 6, 5, 8, 3
rng = np.random.default_rng(1234)


def f32(a):
    return np.asarray(a, dtype=np.float32)


def stats():
    q01 = f32(rng.uniform(-2, 0, STATE_DIM)); q99 = q01 + f32(rng.uniform(0.5, 3, STATE_DIM))
    q99[2] = q01[2]  # zero range -> lerobot substitutes eps
    mean = f32(rng.uniform(-1, 1, STATE_DIM)); std = f32(rng.uniform(0.1, 2, STATE_DIM)); std[4] = 0.0
    aq01 = f32(rng.uniform(-1, 0, ACTION_DIM)); aq99 = aq01 + f32(rng.uniform(0.1, 2, ACTION_DIM))
    amean = f32(rng.uniform(-1, 1, ACTION_DIM)); astd = f32(rng.uniform(0.1, 2, ACTION_DIM))
    return {
        "observation.state": {"q01": q01, "q99": q99, "mean": mean, "std": std,
                              "min": q01 - 1, "max": q99 + 1},
        "action": {"q01": aq01, "q99": aq99, "mean": amean, "std": astd, "min": aq01 - 1, "max": aq99 + 1},
    }


def lerobot_ckpt(name, mode):
    out = FIX / name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    st = stats()
    features = {
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
        "observation.images.base_0_rgb": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 224, 224)),
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
    }
    norm_map = {FeatureType.STATE: mode, FeatureType.ACTION: mode, FeatureType.VISUAL: NormalizationMode.IDENTITY}
    pre = PolicyProcessorPipeline(
        steps=[AddBatchDimensionProcessorStep(), NormalizerProcessorStep(features=features, norm_map=norm_map, stats=st)],
        name="policy_preprocessor",
    )
    post = PolicyProcessorPipeline(
        steps=[UnnormalizerProcessorStep(features={"action": features["action"]}, norm_map=norm_map, stats=st)],
        name="policy_postprocessor",
    )
    pre.save_pretrained(out)
    post.save_pretrained(out)
    # Reload from disk: the expected numbers come from what a checkpoint loads.
    pre = PolicyProcessorPipeline.from_pretrained(out, config_filename="policy_preprocessor.json")
    post = PolicyProcessorPipeline.from_pretrained(out, config_filename="policy_postprocessor.json")
    norm, unnorm = pre.steps[1], post.steps[0]
    states = [f32(rng.uniform(-3, 3, STATE_DIM)) for _ in range(3)]
    exp_states = [
        norm._apply_transform(torch.from_numpy(s), "observation.state", FeatureType.STATE).numpy() for s in states
    ]
    chunk = f32(rng.uniform(-1.2, 1.2, (HORIZON, MODEL_DIM)))
    # lerobot's PI05Policy cuts the model's padded action dim before the postprocessor.
    exp_actions = unnorm._apply_transform(
        torch.from_numpy(chunk[:, :ACTION_DIM].copy()), "action", FeatureType.ACTION, inverse=True
    ).numpy()
    return {
        "dir": name, "mode": mode.value, "states": [s.tolist() for s in states],
        "expected_states": [e.tolist() for e in exp_states],
        "chunk": chunk.reshape(-1).tolist(), "model_dim": MODEL_DIM, "action_dim": ACTION_DIM,
        "expected_actions": exp_actions.reshape(-1).tolist(),
    }


def openpi_ckpt(name):
    out = FIX / name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    st = stats()
    s, a = st["observation.state"], st["action"]
    ns = {"norm_stats": {
        "state": {k: s[k].astype(np.float64).tolist() for k in ("mean", "std", "q01", "q99")},
        "actions": {k: a[k].astype(np.float64).tolist() for k in ("mean", "std", "q01", "q99")},
    }}
    (out / "norm_stats.json").write_text(json.dumps(ns, indent=2) + "\n")
    q01, q99 = (np.asarray(ns["norm_stats"]["state"][k]) for k in ("q01", "q99"))
    aq01, aq99 = (np.asarray(ns["norm_stats"]["actions"][k]) for k in ("q01", "q99"))
    states = [f32(rng.uniform(-3, 3, STATE_DIM)) for _ in range(3)]
    exp_states = [f32((x - q01) / (q99 - q01 + 1e-6) * 2.0 - 1.0) for x in states]
    chunk = f32(rng.uniform(-1.2, 1.2, (HORIZON, MODEL_DIM)))
    # openpi Unnormalize (quantile): stats cover the first dims, the rest pass through;
    # the robot's output transform then keeps the first ACTION_DIM dims.
    d = aq01.shape[-1]
    full = np.concatenate([(chunk[:, :d] + 1.0) / 2.0 * (aq99 - aq01 + 1e-6) + aq01, chunk[:, d:]], axis=-1)
    exp_actions = f32(full[:, :ACTION_DIM])
    return {
        "dir": name, "mode": "QUANTILES", "states": [s.tolist() for s in states],
        "expected_states": [e.tolist() for e in exp_states],
        "chunk": chunk.reshape(-1).tolist(), "model_dim": MODEL_DIM, "action_dim": ACTION_DIM,
        "expected_actions": exp_actions.reshape(-1).tolist(),
    }


def check_prompts():
    from transformers import PreTrainedTokenizerFast

    tok = PreTrainedTokenizerFast(
        tokenizer_file=str(FIX / "tokenizer.json"),
        pad_token="<pad>", bos_token="<bos>", eos_token="<eos>", unk_token="<unk>",
    )
    step = Pi05PrepareStateTokenizerProcessorStep()
    for case in json.loads((FIX / "prompts.json").read_text()):
        state = torch.tensor([case["state"]], dtype=torch.float32).reshape(1, -1)
        tr = {TransitionKey.OBSERVATION: {"observation.state": state},
              TransitionKey.COMPLEMENTARY_DATA: {"task": [case["task"]]}}
        prompt = step(tr)[TransitionKey.COMPLEMENTARY_DATA]["task"][0]
        assert prompt == case["full_prompt"], (prompt, case["full_prompt"])
        # Same call as lerobot TokenizerProcessorStep._tokenize_text
        enc = tok(prompt, max_length=case["max_len"], truncation=True, padding="max_length",
                  padding_side="right", return_tensors="pt")
        assert enc["input_ids"][0].tolist() == case["tokens"], case["task"]
        assert enc["attention_mask"][0].to(torch.bool).tolist() == case["mask"], case["task"]
    print("prompts.json agrees with lerobot + transformers")


def pillow12_images():
    # This venv has Pillow 12 (openpi's has 13, which may run the vertical pass
    # first). Record the Pillow 12 result of openpi_client's _resize_with_pad_pil
    # (copied; openpi_client isn't installed here) for inputs where the order matters.
    import PIL
    from PIL import Image

    assert int(PIL.__version__.split(".")[0]) <= 12, PIL.__version__
    cases = []
    for name, t in (("img_5x200", 48), ("img_300x97", 48)):
        image = Image.open(FIX / f"{name}.png").convert("RGB")
        cur_width, cur_height = image.size
        ratio = max(cur_width / t, cur_height / t)
        rh, rw = int(cur_height / ratio), int(cur_width / ratio)
        resized = image.resize((rw, rh), resample=Image.BILINEAR)
        zero = Image.new(resized.mode, (t, t), 0)
        zero.paste(resized, (max(0, int((t - rw) / 2)), max(0, int((t - rh) / 2))))
        raw = f"{name}_to{t}.pillow12.rgb"
        (FIX / raw).write_bytes(np.asarray(zero).tobytes())
        cases.append({"input": f"{name}.png", "target": t, "expected_hwc_u8": raw})
    (FIX / "images_pillow12.json").write_text(json.dumps(cases, indent=1) + "\n")


def main():
    pillow12_images()
    cases = [lerobot_ckpt("ckpt_lerobot_quantiles", NormalizationMode.QUANTILES),
             lerobot_ckpt("ckpt_lerobot_meanstd", NormalizationMode.MEAN_STD),
             openpi_ckpt("ckpt_openpi")]
    (FIX / "normalize.json").write_text(json.dumps(cases, indent=1) + "\n")
    check_prompts()
    print("wrote", FIX)


if __name__ == "__main__":
    main()
