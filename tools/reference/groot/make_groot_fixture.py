#!/usr/bin/env python
"""A tiny random-weight GR00T N1.5 and its reference outputs, computed by lerobot 0.5.1's own classes.

    GROOT_PY=/work/venv/groot/bin/python   (tools/reference/groot/setup.sh makes it)
    $GROOT_PY tools/reference/groot/make_groot_fixture.py --out tests/fixtures/groot_tiny
    $GROOT_PY tools/reference/groot/make_groot_fixture.py --out tests/fixtures/groot_small_alt --f64 \
        --dit-layers 3 --future-tokens 5 --select-layer 5 --cross-qk-scale 5

The options change sizes (--dit-layers, --future-tokens, --select-layer), scale the DiT
cross-attention's q/k after the draw (--cross-qk-scale: scores × scale², a nearly one-hot softmax
over the VL tokens) and add lerobot's action head in float64 (--f64: reference_f64.safetensors and
the measured max |lerobot f32 − f64| in meta.json, by action_head_f64.py). Without them the output
is groot_tiny's, as before.

Writes, under --out:
  isaac/      the checkpoint as Isaac-GR00T stores it: GR00TN15.save_pretrained's config.json and
              sharded safetensors + model.safetensors.index.json (names `backbone.eagle_model.…`,
              `action_head.…`)
  lerobot/    the same weights as lerobot's GrootPolicy.save_pretrained writes them
              (config.json with "type": "groot", model.safetensors, names `_groot_model.…`), with
              the pre/post-processors (policy_{pre,post}processor.json and their min-max stats) as
              make_groot_pre_post_processors(...) then .save_pretrained write them
  eagle/      the Eagle 2.5 config and tokenizer files the model and processor were built from
              (lerobot reads them from $HF_LEROBOT_HOME/lerobot/eagle2hg-processor-groot-n1p5;
              published GR00T checkpoints do not carry them), plus tokenizer.json
  reference.safetensors, meta.json   inputs and outputs, see tools/reference/groot/README.md

lerobot 0.5.1's GR00T runs offline, on CPU, in float32 after four run-time workarounds (the
installed package is never edited):
  1. no flash-attn: lerobot is installed without its `groot` extra (setup.sh);
  2. the SigLIP tower hard-codes flash_attention_2: SiglipVisionModel.__init__ is wrapped to build
     it with sdpa instead;
  3. + 4. GR00TN15.from_pretrained crashes under transformers 5 and silently re-initialises mlp1:
     the model is constructed directly (GR00TN15(config, path)) and its weights set by
     load_state_dict, so no from_pretrained runs at all;
  5. under transformers 5.3 the processor's `return_tensors="pt"` no longer reaches the Eagle
     image processor: it is given "pt" as its default;
  and Eagle's config/tokenizer, normally fetched from the hub, are tiny ones written into the cache
  directory the code reads. The noise is fixed by replacing torch.randn inside get_action.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

# lerobot reads HF_LEROBOT_HOME at import time: point it at a private temporary cache first,
# and forbid every download.
CACHE = Path(tempfile.mkdtemp(prefix="groot_cache_"))
os.environ["HF_LEROBOT_HOME"] = str(CACHE)
os.environ["HF_MODULES_CACHE"] = str(CACHE / "modules")
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"

import numpy as np  # noqa: E402
import torch  # noqa: E402

ASSETS_REPO = "lerobot/eagle2hg-processor-groot-n1p5"

# ------------------------------------------------------------------------------------------------
# Sizes. Structure as GR00T N1.5 (nvidia/GR00T-N1.5-3B's config.json), widths shrunk.
# ------------------------------------------------------------------------------------------------

VISION = dict(hidden_size=32, intermediate_size=64, num_attention_heads=2, num_hidden_layers=2,
              patch_size=14, image_size=56)
# Qwen3 with head_dim·heads ≠ hidden (as 16·128 ≠ 2048 is not, but Qwen3 allows it): exercises
# the projections' shapes. 5 layers of which select_layer = 3 are kept: the truncation.
TEXT = dict(hidden_size=64, intermediate_size=96, num_attention_heads=4, num_key_value_heads=2,
            head_dim=24, num_hidden_layers=5, rope_theta=1_000_000.0, rms_norm_eps=1e-6)
SELECT_LAYER = 3
TOKENS_PER_IMAGE = (VISION["image_size"] // VISION["patch_size"]) ** 2
STATE_DIM, ACTION_DIM, HORIZON = 12, 6, 16
EMBODIMENTS = 4
EMBODIMENT_TAG = "so100"  # lerobot maps it to id 2 of the 4
DIT = dict(num_attention_heads=4, attention_head_dim=8, num_layers=4, output_dim=48)
FUTURE_TOKENS = 32  # action_head_cfg.num_target_vision_tokens (N1.5: 32)
VL_ATTN = dict(num_attention_heads=2, attention_head_dim=32, num_layers=2)

# Robot-side sizes for the processor path: 2 cameras of 64×80, 5 state and 4 action dimensions.
CAMERAS = ["observation.images.front", "observation.images.wrist"]
CAMERA_HW = (64, 80)
ROBOT_STATE, ROBOT_ACTION = 5, 4
TASK = "pick up the red block"

# The special tokens the processor and chat template use, and Qwen's others, after the BPE vocab.
SPECIAL_TOKENS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<IMG_CONTEXT>", "<img>", "</img>"]


# ------------------------------------------------------------------------------------------------
# Tiny Eagle assets
# ------------------------------------------------------------------------------------------------


def train_tokenizer(out_dir: Path) -> tuple[dict, int]:
    """A byte-level BPE (Qwen2's pre-tokenizer split) learned on a few robot prompts; writes
    vocab.json and merges.txt. Returns the added tokens' ids and the total vocabulary size."""
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers

    qwen_split = (r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*"
                  r"|\s*[\r\n]+|\s+(?!\S)|\s+")
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(qwen_split), behavior="isolated"),
        pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
    ])
    tok.decoder = decoders.ByteLevel()
    corpus = [
        "pick up the red block", "put the cup on the plate", "open the drawer", "close the lid",
        "['pick up the red block']", "<image 1><image 2> system user assistant",
        "You are a helpful assistant.", "move the arm to the left", "stack the blue cube",
    ] * 4
    trainer = trainers.BpeTrainer(vocab_size=340, min_frequency=2, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(corpus, trainer)
    tok.model.save(str(out_dir))  # vocab.json, merges.txt
    base = tok.get_vocab_size()
    added = {t: base + i for i, t in enumerate(SPECIAL_TOKENS)}
    return added, base + len(SPECIAL_TOKENS)


def write_eagle_assets(cache_dir: Path, vocab_size: int, added: dict) -> dict:
    """The files ensure_eagle_cache_ready would fetch, tiny: config.json (Eagle 2.5 with the sizes
    above), tokenizer and processor configs, and the chat template."""
    image_token = added["<IMG_CONTEXT>"]
    config = {
        "architectures": ["Eagle25VLForConditionalGeneration"],
        "auto_map": {
            "AutoConfig": "configuration_eagle2_5_vl.Eagle25VLConfig",
            "AutoModel": "modeling_eagle2_5_vl.Eagle25VLForConditionalGeneration",
        },
        "model_type": "eagle_2_5_vl",
        # The released config asks for flash_attention_2, which does not exist here.
        "_attn_implementation": "sdpa",
        "downsample_ratio": 0.5,
        "dynamic_image_size": True,
        "force_image_size": VISION["image_size"],
        "image_token_index": image_token,
        "loss_version": "efficient_v2_cp_head",
        "max_dynamic_tiles": 12,
        "min_dynamic_tiles": 1,
        "mlp_checkpoint": False,
        "mlp_connector_layers": 1,
        "pad2square": False,
        "select_layer": -1,
        "template": "qwen3-chat",
        "use_backbone_lora": 0,
        "use_llm_lora": 0,
        "use_pixel_shuffle": False,
        "use_thumbnail": True,
        "text_config": {
            "architectures": ["Qwen3ForCausalLM"],
            "model_type": "qwen3",
            "attention_bias": False,
            "attention_dropout": 0.0,
            "bos_token_id": added["<|endoftext|>"],
            "eos_token_id": added["<|im_end|>"],
            "hidden_act": "silu",
            "max_position_embeddings": 512,
            "tie_word_embeddings": True,
            "use_sliding_window": False,
            "sliding_window": None,
            "vocab_size": vocab_size,
            **TEXT,
        },
        "vision_config": {
            "model_type": "siglip_vision_model",
            "hidden_act": "gelu_pytorch_tanh",
            "layer_norm_eps": 1e-6,
            "num_channels": 3,
            "attention_dropout": 0.0,
            **VISION,
        },
    }
    (cache_dir / "config.json").write_text(json.dumps(config, indent=2))
    (cache_dir / "generation_config.json").write_text(json.dumps({"bos_token_id": added["<|endoftext|>"]}))
    (cache_dir / "added_tokens.json").write_text(json.dumps(added, indent=2))
    decoder = {
        str(i): {"content": t, "lstrip": False, "normalized": False, "rstrip": False,
                 "single_word": False, "special": True}
        for t, i in added.items()
    }
    (cache_dir / "tokenizer_config.json").write_text(json.dumps({
        "add_bos_token": False, "add_eos_token": False, "add_prefix_space": False,
        "added_tokens_decoder": decoder,
        "additional_special_tokens": ["<|im_start|>", "<|im_end|>", "<IMG_CONTEXT>", "<img>", "</img>"],
        "bos_token": None, "eos_token": "<|im_end|>", "pad_token": "<|endoftext|>", "unk_token": None,
        "clean_up_tokenization_spaces": False, "errors": "replace", "model_max_length": 16384,
        "split_special_tokens": False, "tokenizer_class": "Qwen2Tokenizer",
        "processor_class": "Eagle25VLProcessor",
        "auto_map": {"AutoProcessor": "processing_eagle2_5_vl.Eagle25VLProcessor"},
    }, indent=2))
    (cache_dir / "special_tokens_map.json").write_text(json.dumps({
        "additional_special_tokens": ["<|im_start|>", "<|im_end|>", "<IMG_CONTEXT>", "<img>", "</img>"],
        "eos_token": "<|im_end|>", "pad_token": "<|endoftext|>",
    }, indent=2))
    auto_map = {
        "AutoImageProcessor": "image_processing_eagle2_5_vl_fast.Eagle25VLImageProcessorFast",
        "AutoProcessor": "processing_eagle2_5_vl.Eagle25VLProcessor",
    }
    size = VISION["image_size"]
    (cache_dir / "preprocessor_config.json").write_text(json.dumps({
        "auto_map": auto_map, "crop_size": None, "data_format": "channels_first",
        "default_to_square": False, "device": None, "do_center_crop": None, "do_convert_rgb": True,
        "do_normalize": True, "do_pad": False, "do_rescale": True, "do_resize": False,
        "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5], "input_data_format": None,
        "image_processor_type": "Eagle25VLImageProcessorFast", "max_dynamic_tiles": 12,
        "min_dynamic_tiles": 1, "pad_during_tiling": False, "processor_class": "Eagle25VLProcessor",
        "resample": 3, "rescale_factor": 1 / 255, "return_tensors": None,
        "size": {"height": size, "width": size}, "tokens_per_tile": TOKENS_PER_IMAGE, "use_thumbnail": True,
    }, indent=2))
    (cache_dir / "processor_config.json").write_text(json.dumps({
        "auto_map": auto_map, "image_end_token": "</img>", "image_placeholder": "image",
        "image_start_token": "<img>", "image_token": "<IMG_CONTEXT>", "processor_class": "Eagle25VLProcessor",
        "tokens_per_tile": TOKENS_PER_IMAGE, "video_placeholder": "video", "video_token": "<IMG_CONTEXT>",
        "vision_feature_select_strategy": None,
    }, indent=2))
    # The processor's template as Eagle 2.5 ships it, in effect: a default system turn, then each
    # turn's images as <image-N> placeholders and its texts, then the assistant prompt.
    template = (
        "{% set image_count = namespace(value=0) %}"
        "{% for message in messages %}"
        "{% if loop.first and message['role'] != 'system' %}"
        "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
        "<|im_start|>{{ message['role'] }}\n"
        "{% if message['content'] is string %}{{ message['content'] }}<|im_end|>\n"
        "{% else %}{% for content in message['content'] %}"
        "{% if content['type'] == 'image' %}{% set image_count.value = image_count.value + 1 %}"
        "<image-{{ image_count.value }}>"
        "{% elif 'text' in content %}{{ content['text'] }}{% endif %}"
        "{% endfor %}<|im_end|>\n{% endif %}{% endfor %}"
        "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
    )
    (cache_dir / "chat_template.json").write_text(json.dumps({"chat_template": template}, indent=2))
    return config


# ------------------------------------------------------------------------------------------------
# Run-time workarounds
# ------------------------------------------------------------------------------------------------


def siglip_without_flash_attention():
    """Eagle25VLForConditionalGeneration sets the vision config to flash_attention_2 right before
    building SiglipVisionModel; build it with sdpa (exact attention) instead."""
    from transformers.models.siglip import modeling_siglip

    cls = modeling_siglip.SiglipVisionModel
    if getattr(cls, "_groot_fixture_patched", False):
        return
    original = cls.__init__

    def init(self, config, *args, **kwargs):
        if config._attn_implementation == "flash_attention_2":
            config._attn_implementation = "sdpa"
        original(self, config, *args, **kwargs)

    cls.__init__ = init
    cls._groot_fixture_patched = True


@contextmanager
def fixed_randn(noise: torch.Tensor):
    """get_action draws its initial actions with torch.randn(size=…): hand it `noise` instead."""
    original = torch.randn
    calls = []

    def randn(*args, **kwargs):
        size = kwargs.get("size", args[0] if args else None)
        if tuple(size) != tuple(noise.shape):
            raise AssertionError(f"unexpected torch.randn{tuple(size)}, noise is {tuple(noise.shape)}")
        calls.append(tuple(size))
        return noise.clone().to(dtype=kwargs.get("dtype", noise.dtype))

    torch.randn = randn
    try:
        yield calls
    finally:
        torch.randn = original


# ------------------------------------------------------------------------------------------------
# Model
# ------------------------------------------------------------------------------------------------


def groot_config_dict(eagle_config: dict) -> dict:
    """GR00TN15Config's fields, as nvidia/GR00T-N1.5-3B's config.json has them, sizes shrunk."""
    llm = eagle_config["text_config"]["hidden_size"]
    inner = DIT["num_attention_heads"] * DIT["attention_head_dim"]
    return {
        "action_dim": ACTION_DIM,
        "action_horizon": HORIZON,
        "compute_dtype": "float32",
        "backbone_cfg": {
            "eagle_path": "NVEagle/eagle_er-qwen3_1_7B-Siglip2_400M_stage1_5_128gpu_er_v7_1mlp_nops",
            "load_bf16": False,
            "project_to_dim": None,
            "reproject_vision": False,
            "select_layer": SELECT_LAYER,
            "tune_llm": False,
            "tune_visual": True,
            "use_flash_attention": False,
        },
        "action_head_cfg": {
            "action_dim": ACTION_DIM,
            "action_horizon": HORIZON,
            "add_pos_embed": True,
            "backbone_embedding_dim": llm,
            "diffusion_model_cfg": {
                **DIT,
                "cross_attention_dim": llm,
                "dropout": 0.2,
                "final_dropout": True,
                "interleave_self_attention": True,
                "norm_type": "ada_norm",
                "positional_embeddings": None,
            },
            "hidden_size": DIT["output_dim"],
            "input_embedding_dim": inner,
            "max_action_dim": ACTION_DIM,
            "max_num_embodiments": EMBODIMENTS,
            "max_seq_len": 64,
            "max_state_dim": STATE_DIM,
            "model_dtype": "float32",
            "noise_beta_alpha": 1.5,
            "noise_beta_beta": 1.0,
            "noise_s": 0.999,
            "num_inference_timesteps": 4,
            "num_target_vision_tokens": FUTURE_TOKENS,
            "num_timestep_buckets": 1000,
            "tune_diffusion_model": True,
            "tune_projector": True,
            "use_vlln": True,
            "vl_self_attention_cfg": {
                **VL_ATTN,
                "dropout": 0.2,
                "final_dropout": True,
                "positional_embeddings": None,
            },
        },
    }


@torch.no_grad()
def randomize_(model: torch.nn.Module, seed: int, qk_gain: float, other_qk_gain: float) -> dict:
    """Every parameter drawn anew (lerobot/diffusers zero-initialise some, e.g. the category biases).

    Matrices N(0, 1/fan_in) — the DiT's to_q/to_k with gain `qk_gain` so the attention that is
    captured is far from uniform, the other q/k projections (SigLIP, Qwen3, VL self-attention) with
    `other_qk_gain`: sharp attention there only makes the reference itself ill-conditioned in f32
    (it moves the DiT's input by more than f32 rounding can be told apart from); embodiment-specific W (E, in, out) N(0, 1/in); biases N(0, 0.1²);
    norm weights 1 + N(0, 0.2²) (Qwen3's RMSNorm multiplies by w, LayerNorm by its weight); LayerNorm
    biases N(0, 0.1²); token embedding and the learned position / future tokens N(0, 1)."""
    g = torch.Generator().manual_seed(seed)
    stats: dict[str, int] = {}
    for name, p in model.named_parameters():
        leaf = name.rsplit(".", 1)[-1]
        if name.endswith("embed_tokens.weight") or "position_embedding" in name or "future_tokens" in name:
            p.normal_(0.0, 1.0, generator=g)
            kind = "embedding"
        elif leaf == "W":
            p.normal_(0.0, 1.0 / math.sqrt(p.shape[1]), generator=g)
            kind = "category_W"
        elif p.ndim == 1 and leaf == "weight":
            p.normal_(0.0, 0.2, generator=g).add_(1.0)
            kind = "norm_weight"
        elif p.ndim <= 2 and (leaf == "bias" or leaf == "b"):
            p.normal_(0.0, 0.1, generator=g)
            kind = "bias"
        else:
            fan_in = p[0].numel()
            qk = any(s in name for s in (".q_proj.", ".k_proj.", ".to_q.", ".to_k."))
            in_dit = name.startswith("action_head.model.")
            gain = (qk_gain if in_dit else other_qk_gain) if qk else 1.0
            p.normal_(0.0, gain / math.sqrt(fan_in), generator=g)
            kind = "matrix"
        stats[kind] = stats.get(kind, 0) + 1
    return stats


@torch.no_grad()
def scale_cross_attention_(model: torch.nn.Module, scale: float) -> list[str]:
    """Multiplies the DiT cross-attention blocks' to_q and to_k (weight and bias) by `scale`, after
    randomize_ drew them (so every other parameter is the draw of the unscaled model): each score
    q·k over the VL tokens becomes exactly scale² times what it was, and the softmax over them
    saturates towards one-hot. Returns the names scaled."""
    names = []
    if scale == 1.0:
        return names
    for i, block in enumerate(model.action_head.model.transformer_blocks):
        attn = block.attn1
        if not attn.is_cross_attention:
            continue
        for proj in ("to_q", "to_k"):
            for leaf, p in getattr(attn, proj).named_parameters():
                p.mul_(scale)
                names.append(f"action_head.model.transformer_blocks.{i}.attn1.{proj}.{leaf}")
    assert names, "no cross-attention block"
    return names


def build_model(eagle_config: dict, out_dir: Path):
    from lerobot.policies.groot.groot_n1 import GR00TN15, GR00TN15Config

    siglip_without_flash_attention()
    config = GR00TN15Config(**groot_config_dict(eagle_config))
    model = GR00TN15(config, local_model_path=str(out_dir))
    model.eval()
    vision = model.backbone.eagle_model.vision_model
    assert vision.config._attn_implementation == "sdpa", vision.config._attn_implementation
    layers = model.backbone.eagle_model.language_model.model.layers
    assert len(layers) == SELECT_LAYER, f"{len(layers)} LLM layers kept, want {SELECT_LAYER}"
    return model


# ------------------------------------------------------------------------------------------------
# Hooks: intermediate outputs and attention
# ------------------------------------------------------------------------------------------------


class Recorder:
    """Backbone features, VL features after the action head's self-attention, each step's velocity,
    and every DiT block's post-softmax attention at every step.

    The DiT's diffusers Attention modules keep their own processor (sdpa) for the output; the
    wrapper below only *also* computes softmax(scale·QKᵀ) from the same projections for the record,
    exactly what diffusers' eager AttnProcessor computes (attn.get_attention_scores)."""

    def __init__(self, model):
        self.model = model
        self.backbone_features = None
        self.vl_features = None
        self.velocities: list[torch.Tensor] = []
        self.attention: dict[int, list[torch.Tensor]] = {}
        self.handles = []

    def __enter__(self):
        head = self.model.action_head
        self.handles.append(self.model.backbone.register_forward_hook(self._backbone))
        self.handles.append(head.vl_self_attention.register_forward_hook(self._vl))
        self.handles.append(head.action_decoder.register_forward_hook(self._decoder))
        for i, block in enumerate(head.model.transformer_blocks):
            attn = block.attn1
            original = attn.processor
            attn.set_processor(_RecordingProcessor(original, self, i))
            self.handles.append((attn, original))
        return self

    def __exit__(self, *exc):
        for h in self.handles:
            if isinstance(h, tuple):
                h[0].set_processor(h[1])
            else:
                h.remove()

    def _backbone(self, module, inputs, output):
        self.backbone_features = output["backbone_features"].detach().clone()

    def _vl(self, module, inputs, output):
        self.vl_features = output.detach().clone()

    def _decoder(self, module, inputs, output):
        self.velocities.append(output[:, -HORIZON:].detach().clone())


class _RecordingProcessor:
    def __init__(self, inner, recorder: Recorder, block: int):
        self.inner = inner
        self.recorder = recorder
        self.block = block

    def __call__(self, attn, hidden_states, encoder_hidden_states=None, attention_mask=None, **kwargs):
        assert attention_mask is None
        context = hidden_states if encoder_hidden_states is None else encoder_hidden_states
        query = attn.head_to_batch_dim(attn.to_q(hidden_states))
        key = attn.head_to_batch_dim(attn.to_k(context))
        probs = attn.get_attention_scores(query, key, None)  # (B·heads, Lq, Lk)
        b = hidden_states.shape[0]
        self.recorder.attention.setdefault(self.block, []).append(
            probs.reshape(b, attn.heads, probs.shape[1], probs.shape[2])[0].detach().clone()
        )
        return self.inner(attn, hidden_states, encoder_hidden_states=encoder_hidden_states,
                          attention_mask=attention_mask, **kwargs)


# ------------------------------------------------------------------------------------------------
# Inputs through lerobot's own processor
# ------------------------------------------------------------------------------------------------


def robot_inputs(seed: int):
    g = torch.Generator().manual_seed(seed + 17)
    h, w = CAMERA_HW
    # Frames as lerobot datasets give them: float in [0, 1], channels first; a smooth pattern
    # plus noise so the bicubic resize has structure to work on.
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    frames = {}
    for i, cam in enumerate(CAMERAS):
        base = torch.stack([(xx + 0.3 * i) % 1.0, yy, (xx * yy + 0.5 * i) % 1.0])
        frames[cam] = (0.8 * base + 0.2 * torch.rand((3, h, w), generator=g)).clamp(0, 1)
    state = torch.randn(ROBOT_STATE, generator=g) * 2.0
    stats = {
        "observation.state": {
            "min": (torch.arange(ROBOT_STATE, dtype=torch.float32) * -0.5 - 3.0),
            "max": (torch.arange(ROBOT_STATE, dtype=torch.float32) * 0.7 + 2.5),
        },
        "action": {
            "min": torch.tensor([-1.0, -2.0, 0.0, -0.5]),
            "max": torch.tensor([1.0, 3.0, 0.0, 1.5]),  # one constant dimension
        },
    }
    return frames, state, stats


def lerobot_policy_config():
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.groot.configuration_groot import GrootConfig

    h, w = CAMERA_HW
    inputs = {cam: PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w)) for cam in CAMERAS}
    inputs["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(ROBOT_STATE,))
    return GrootConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(ROBOT_ACTION,))},
        max_state_dim=STATE_DIM,
        max_action_dim=ACTION_DIM,
        chunk_size=HORIZON,
        n_action_steps=HORIZON,
        embodiment_tag=EMBODIMENT_TAG,
        # A LeRobot checkpoint stores only the policy settings; the sizes come from the base
        # model. Here that is the Isaac-layout copy beside it (lerobot resolves a path that is
        # not a hub id as a local directory).
        base_model_path="../isaac",
        use_bf16=False,
        device="cpu",
        push_to_hub=False,
    )


def image_processor_returns_tensors():
    """Under transformers 5.3 the collate step's `return_tensors="pt"` no longer reaches the Eagle
    image processor (it is passed beside an explicit `images_kwargs`, and then only that dict is
    read for images), which then hands back a list and the processor fails on `.shape`. Give the
    image processor "pt" as its own default instead; nothing else about it changes."""
    from lerobot.policies.groot import processor_groot

    if getattr(processor_groot, "_groot_fixture_patched", False):
        return
    original = processor_groot._build_eagle_processor

    def build(*args, **kwargs):
        proc = original(*args, **kwargs)
        proc.image_processor.return_tensors = "pt"
        return proc

    processor_groot._build_eagle_processor = build
    processor_groot._groot_fixture_patched = True


def make_processors(policy_config, stats):
    from lerobot.policies.groot.processor_groot import make_groot_pre_post_processors

    return make_groot_pre_post_processors(policy_config, dataset_stats=stats)


def preprocess(policy_config, frames, state, stats):
    image_processor_returns_tensors()

    pre, post = make_processors(policy_config, stats)
    batch = {**frames, "observation.state": state, "task": TASK}
    return pre(batch), post


# ------------------------------------------------------------------------------------------------
# Saving
# ------------------------------------------------------------------------------------------------


def save_isaac(model, out: Path) -> None:
    """GR00TN15.save_pretrained, sharded so that the index path is exercised."""
    model.save_pretrained(str(out), safe_serialization=True, max_shard_size="200KB")
    index = out / "model.safetensors.index.json"
    assert index.is_file(), "expected a sharded checkpoint"


def save_lerobot(model, policy_config, out: Path) -> None:
    """GrootPolicy.save_pretrained on a policy wrapping `model` (its constructor would call
    GR00TN15.from_pretrained: replaced for the construction only)."""
    from lerobot.policies.groot.modeling_groot import GrootPolicy

    original = GrootPolicy._create_groot_model
    GrootPolicy._create_groot_model = lambda self: model
    try:
        policy = GrootPolicy(policy_config)
    finally:
        GrootPolicy._create_groot_model = original
    policy.save_pretrained(str(out))


def run_f64(out: Path) -> dict:
    """action_head_f64.py (another process: it imports this module afresh) on the fixture just
    written: lerobot's action head from isaac/, in float32 and in float64, on reference.safetensors'
    backbone features, state, embodiment and noise. Writes reference_f64.safetensors; returns its
    measured max |Δ| (the script's own float32 run must reproduce the reference exactly)."""
    import subprocess

    from safetensors import safe_open

    path = out / "reference_f64.safetensors"
    subprocess.run([sys.executable, str(Path(__file__).resolve().parent / "action_head_f64.py"),
                    "--dir", str(out / "isaac"), "--reference", str(out / "reference.safetensors"),
                    "--out", str(path)], check=True)
    with safe_open(str(path), framework="pt") as f:
        rows = json.loads(f.metadata()["max_abs_diff"])
    for k, row in rows.items():
        assert row["script_f32_vs_reference"] == 0.0, (k, row)
    return {
        "file": path.name,
        "what": "lerobot's FlowmatchingActionHead.get_action in float64 (tools/reference/groot/action_head_f64.py) "
                "on reference.safetensors' backbone_features, state, embodiment_id, noise; its float32 run "
                "reproduces reference.safetensors exactly",
        "max_abs_lerobot_f32_vs_f64": {k: row["reference_f32_vs_f64"] for k, row in rows.items()},
        "max_abs_lerobot_f32_vs_f64_per_step": {
            k: row["reference_f32_vs_f64_per_step"] for k, row in rows.items() if "reference_f32_vs_f64_per_step" in row},
    }


def main(argv=None) -> int:
    global SELECT_LAYER, FUTURE_TOKENS, DIT
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--qk-gain", type=float, default=2.0, help="gain of the DiT's q/k projections")
    ap.add_argument("--other-qk-gain", type=float, default=1.0, help="gain of every other q/k projection")
    ap.add_argument("--dit-layers", type=int, default=DIT["num_layers"],
                    help="DiT blocks (diffusion_model_cfg.num_layers; even ones cross-attend)")
    ap.add_argument("--future-tokens", type=int, default=FUTURE_TOKENS,
                    help="action_head_cfg.num_target_vision_tokens")
    ap.add_argument("--select-layer", type=int, default=SELECT_LAYER,
                    help="backbone_cfg.select_layer: language-model layers kept (of %d)" % TEXT["num_hidden_layers"])
    ap.add_argument("--cross-qk-scale", type=float, default=1.0,
                    help="multiplies the DiT cross-attention blocks' to_q/to_k (weight and bias) after the "
                         "draw: scores over the VL tokens × scale², towards a one-hot softmax")
    ap.add_argument("--f64", action="store_true",
                    help="also run action_head_f64.py on the fixture: reference_f64.safetensors and the "
                         "measured |lerobot f32 - f64| in meta.json")
    args = ap.parse_args(argv)
    SELECT_LAYER, FUTURE_TOKENS = args.select_layer, args.future_tokens
    DIT = {**DIT, "num_layers": args.dit_layers}
    torch.manual_seed(args.seed)
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))

    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)

    # 1. Tiny Eagle assets where lerobot looks for them.
    cache_dir = CACHE / ASSETS_REPO
    cache_dir.mkdir(parents=True)
    added, vocab_size = train_tokenizer(cache_dir)
    eagle_config = write_eagle_assets(cache_dir, vocab_size, added)

    # 2. The model through lerobot's classes, every weight random.
    model = build_model(eagle_config, out)
    stats = randomize_(model, args.seed, args.qk_gain, args.other_qk_gain)
    scaled = scale_cross_attention_(model, args.cross_qk_scale)

    # 3. Both checkpoint layouts; the reference runs on weights read back from the Isaac one.
    save_isaac(model, out / "isaac")
    policy_config = lerobot_policy_config()
    save_lerobot(model, policy_config, out / "lerobot")
    from safetensors.torch import load_file

    state_dict = {}
    index = json.loads((out / "isaac" / "model.safetensors.index.json").read_text())
    for shard in sorted(set(index["weight_map"].values())):
        state_dict.update(load_file(out / "isaac" / shard))
    fresh = build_model(eagle_config, out)
    missing, unexpected = fresh.load_state_dict(state_dict, strict=False)
    # Only the tied lm_head may be absent from the file (save_pretrained drops tied copies).
    assert all(k.endswith("lm_head.weight") for k in missing), missing
    assert not unexpected, unexpected
    fresh.eval()
    for (n, a), (_, b) in zip(model.state_dict().items(), fresh.state_dict().items()):
        assert torch.equal(a, b), n
    model = fresh

    # 4. Inputs through lerobot's processor: frames + task + raw state → eagle_* tensors, state.
    frames, robot_state, norm_stats = robot_inputs(args.seed)
    processed, post = preprocess(policy_config, frames, robot_state, norm_stats)
    comp = processed["complementary_data"] if "complementary_data" in processed else processed
    inputs = {k: v for k, v in processed.items() if k.startswith("eagle_") or k in ("state", "state_mask", "embodiment_id")}
    print("processor outputs:", {k: tuple(v.shape) if hasattr(v, "shape") else v for k, v in inputs.items()})

    g = torch.Generator().manual_seed(args.seed + 99)
    noise = torch.randn((1, HORIZON, ACTION_DIM), generator=g, dtype=torch.float32)

    # 5. Reference run.
    with torch.no_grad(), Recorder(model) as rec, fixed_randn(noise) as calls:
        out_batch = model.get_action(dict(inputs))
    assert calls == [tuple(noise.shape)], calls
    actions = out_batch["action_pred"].detach().clone()
    n_blocks = len(model.action_head.model.transformer_blocks)
    steps = model.action_head.num_inference_timesteps
    for i in range(n_blocks):
        assert len(rec.attention[i]) == steps, (i, len(rec.attention[i]))
    self_blocks = [i for i in range(n_blocks) if i % 2 == 1]
    cross_blocks = [i for i in range(n_blocks) if i % 2 == 0]
    self_attention = torch.stack([torch.stack([rec.attention[i][s] for i in self_blocks]) for s in range(steps)])
    cross_attention = torch.stack([torch.stack([rec.attention[i][s] for i in cross_blocks]) for s in range(steps)])

    # lerobot's postprocessor on the model output (it keeps the last step of the chunk).
    post_action = post(actions[:, :, :])
    # ... and on every step of the chunk, one (B, D) row at a time: the chunk a robot executes.
    robot_actions = torch.stack(
        [torch.as_tensor(post(actions[:, t, :].clone())) for t in range(actions.shape[1])], dim=1)
    # The processors as lerobot saves them beside the policy (their stats in safetensors).
    pre_for_save, post_for_save = make_processors(policy_config, norm_stats)
    pre_for_save.save_pretrained(str(out / "lerobot"))
    post_for_save.save_pretrained(str(out / "lerobot"))

    ref = {
        "input_ids": inputs["eagle_input_ids"].to(torch.int64).contiguous(),
        "attention_mask": inputs["eagle_attention_mask"].to(torch.int64).contiguous(),
        "pixel_values": inputs["eagle_pixel_values"].to(torch.float32).contiguous(),
        "state": inputs["state"].to(torch.float32).contiguous(),
        "embodiment_id": inputs["embodiment_id"].to(torch.int64).contiguous(),
        "noise": noise,
        "backbone_features": rec.backbone_features.contiguous(),
        "vl_features": rec.vl_features.contiguous(),
        "velocities": torch.stack(rec.velocities).contiguous(),
        "actions": actions.contiguous(),
        "self_attention": self_attention.contiguous(),
        "cross_attention": cross_attention.contiguous(),
        "post_action": torch.as_tensor(post_action).to(torch.float32).contiguous(),
        "robot_actions": robot_actions.to(torch.float32).contiguous(),
        "robot_state": robot_state.contiguous(),
        "state_min": norm_stats["observation.state"]["min"],
        "state_max": norm_stats["observation.state"]["max"],
        "action_min": norm_stats["action"]["min"],
        "action_max": norm_stats["action"]["max"],
    }
    for i, cam in enumerate(CAMERAS):
        # The frames as the processor saw them: uint8 by truncation, (H, W, 3).
        ref[f"frame{i}"] = (frames[cam].clamp(0, 1) * 255.0).to(torch.uint8).permute(1, 2, 0).contiguous()
    from safetensors.torch import save_file

    save_file(ref, str(out / "reference.safetensors"))

    # 6. The Eagle assets beside the checkpoints, plus tokenizer.json for Rust's `tokenizers`.
    eagle_out = out / "eagle"
    eagle_out.mkdir()
    for name in ["config.json", "vocab.json", "merges.txt", "added_tokens.json", "tokenizer_config.json",
                 "special_tokens_map.json", "chat_template.json", "preprocessor_config.json",
                 "processor_config.json", "generation_config.json"]:
        shutil.copy(cache_dir / name, eagle_out / name)
    from transformers import AutoProcessor

    proc = AutoProcessor.from_pretrained(str(cache_dir), trust_remote_code=True, use_fast=True)
    proc.tokenizer.backend_tokenizer.save(str(eagle_out / "tokenizer.json"))
    prompt = proc.apply_chat_template(
        [{"role": "user", "content": [{"type": "image", "image": None}] * len(CAMERAS)
          + [{"type": "text", "text": str([TASK])}]}], tokenize=False, add_generation_prompt=True)

    import importlib.metadata as md

    sa, ca = self_attention, cross_attention
    # Each (step, head, query) row's largest probability: how close to one-hot the softmax is.
    ca_row_max = ca.amax(dim=-1)  # (steps, blocks, heads, queries)
    meta = {
        "seed": args.seed,
        "qk_gain": args.qk_gain,
        "other_qk_gain": args.other_qk_gain,
        "dit_layers": args.dit_layers,
        "future_tokens": args.future_tokens,
        "select_layer": args.select_layer,
        "cross_qk_scale": args.cross_qk_scale,
        "cross_qk_scaled": scaled,
        "command": " ".join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:])),
        "versions": {p: md.version(p) for p in ["lerobot", "torch", "transformers", "diffusers"]},
        "task": TASK,
        "prompt": prompt,
        "cameras": CAMERAS,
        "embodiment_tag": EMBODIMENT_TAG,
        "randomized": stats,
        "shapes": {k: list(v.shape) for k, v in ref.items()},
        "self_attention_max_weight_per_block": [float(sa[:, b].max()) for b in range(sa.shape[1])],
        "cross_attention_max_weight_per_block": [float(ca[:, b].max()) for b in range(ca.shape[1])],
        "cross_attention_row_max_per_block": [
            {"min": float(ca_row_max[:, b].min()), "median": float(ca_row_max[:, b].median()),
             "rows_above_0.99": float((ca_row_max[:, b] > 0.99).double().mean())}
            for b in range(ca.shape[1])],
        "self_attention_blocks": self_blocks,
        "cross_attention_blocks": cross_blocks,
    }
    if args.f64:
        meta["f64_reference"] = run_f64(out)
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    shutil.rmtree(CACHE, ignore_errors=True)
    print(json.dumps({k: meta[k] for k in ["shapes", "self_attention_max_weight_per_block",
                                           "cross_attention_max_weight_per_block",
                                           "cross_attention_row_max_per_block"]
                      + (["f64_reference"] if args.f64 else [])}, indent=1))
    print("actions[0, :3]:", actions[0, :3])
    return 0


if __name__ == "__main__":
    sys.exit(main())
