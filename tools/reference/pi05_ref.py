"""Shared helpers for building / loading lerobot-0.6.1 PI05 reference models.

lerobot hard-codes the model sizes (``get_gemma_config`` tables, vocab 257152, SigLIP So400m
vision tower with intermediate 4304 / projection 2048). To build arbitrary (tiny) sizes we
patch three module globals of ``lerobot.policies.pi05.modeling_pi05`` for the duration of
model construction only (``patched_sizes``):

* ``get_gemma_config``: "gemma_2b" -> architecture["vlm"], "gemma_300m" -> architecture["expert"]
  (the config keeps lerobot's default variant names, which PI05Config validates),
* ``PaliGemmaForConditionalGenerationWithPiGemma``: fixes up the HF PaliGemma config that
  ``PaliGemmaWithExpertModel.__init__`` produced (vision sizes, projection_dim, vocab) right
  before the real class is instantiated,
* ``PiGemmaForCausalLM``: same for the action expert's GemmaConfig (vocab only).

Everything else (forward code, masks, dtype handling) is lerobot's, unmodified.

Checkpoint schema (``config.json``): lerobot's serialised PI05Config (``"type": "pi05"``) plus
``"architecture": {"vlm": {...}, "expert": {...}, "vision": {...}}``.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import tempfile
from pathlib import Path

import torch

import draccus
from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.policies.pi05 import modeling_pi05
from lerobot.policies.pi05.configuration_pi05 import PI05Config
from lerobot.policies.pi05.modeling_pi05 import GemmaConfig as _LeGemmaConfig
from lerobot.policies.pi05.modeling_pi05 import PI05Policy

VLM_KEYS = ("width", "depth", "mlp_dim", "num_heads", "num_kv_heads", "head_dim", "vocab_size")
EXPERT_KEYS = ("width", "depth", "mlp_dim", "num_heads", "num_kv_heads", "head_dim")
VISION_KEYS = (
    "hidden_size",
    "intermediate_size",
    "num_hidden_layers",
    "num_attention_heads",
    "patch_size",
    "image_size",
)

# Sizes lerobot builds for paligemma_variant="gemma_2b", action_expert_variant="gemma_300m".
FULL_ARCHITECTURE = {
    "vlm": dict(width=2048, depth=18, mlp_dim=16384, num_heads=8, num_kv_heads=1, head_dim=256, vocab_size=257152),
    "expert": dict(width=1024, depth=18, mlp_dim=4096, num_heads=8, num_kv_heads=1, head_dim=256),
    "vision": dict(
        hidden_size=1152,
        intermediate_size=4304,
        num_hidden_layers=27,
        num_attention_heads=16,
        patch_size=14,
        image_size=224,
    ),
}

CAMERA_KEYS = [
    "observation.images.base_0_rgb",
    "observation.images.left_wrist_0_rgb",
    "observation.images.right_wrist_0_rgb",
]


def validate_architecture(arch: dict) -> None:
    for part, keys in (("vlm", VLM_KEYS), ("expert", EXPERT_KEYS), ("vision", VISION_KEYS)):
        got = set(arch[part])
        if got != set(keys):
            raise ValueError(f"architecture.{part}: expected keys {sorted(keys)}, got {sorted(got)}")
    v, e = arch["vlm"], arch["expert"]
    # The expert attends to the VLM's KV cache layer by layer.
    for k in ("depth", "num_kv_heads", "head_dim"):
        if v[k] != e[k]:
            raise ValueError(f"vlm.{k} ({v[k]}) must equal expert.{k} ({e[k]})")
    if arch["vision"]["image_size"] % arch["vision"]["patch_size"]:
        raise ValueError("vision.image_size must be a multiple of vision.patch_size")


@contextlib.contextmanager
def patched_sizes(arch: dict, module=modeling_pi05):
    """Make lerobot's PI05Pytorch constructor build the sizes in `arch` (see module doc).

    module: the lerobot modeling module whose globals are patched; `lerobot.policies.pi0.modeling_pi0`
    builds PI0Pytorch from the same three globals.
    """
    validate_architecture(arch)
    vlm, expert, vision = arch["vlm"], arch["expert"], arch["vision"]
    vocab = vlm["vocab_size"]

    orig_get = module.get_gemma_config
    orig_pali = module.PaliGemmaForConditionalGenerationWithPiGemma
    orig_expert = module.PiGemmaForCausalLM

    def get_gemma_config(variant):
        src = {"gemma_2b": vlm, "gemma_300m": expert}.get(variant)
        if src is None:
            raise ValueError(f"patched get_gemma_config: unexpected variant {variant}")
        return _LeGemmaConfig(**{k: src[k] for k in EXPERT_KEYS})

    def make_paligemma(config):
        vc = config.vision_config
        vc.hidden_size = vision["hidden_size"]
        vc.intermediate_size = vision["intermediate_size"]
        vc.num_hidden_layers = vision["num_hidden_layers"]
        vc.num_attention_heads = vision["num_attention_heads"]
        vc.patch_size = vision["patch_size"]
        vc.image_size = vision["image_size"]
        vc.projection_dim = vlm["width"]  # projector maps vision hidden -> VLM width
        vc.vocab_size = vocab
        config.projection_dim = vlm["width"]
        config.hidden_size = vlm["width"]
        config._vocab_size = vocab  # noqa: SLF001
        config.vocab_size = vocab
        config.image_token_index = vocab
        config.text_config.vocab_size = vocab
        config.text_config.num_image_tokens = (vc.image_size // vc.patch_size) ** 2
        return orig_pali(config=config)

    def make_expert(config):
        config.vocab_size = vocab
        return orig_expert(config=config)

    module.get_gemma_config = get_gemma_config
    module.PaliGemmaForConditionalGenerationWithPiGemma = make_paligemma
    module.PiGemmaForCausalLM = make_expert
    try:
        yield
    finally:
        module.get_gemma_config = orig_get
        module.PaliGemmaForConditionalGenerationWithPiGemma = orig_pali
        module.PiGemmaForCausalLM = orig_expert


def check_built_sizes(model: "modeling_pi05.PI05Pytorch", arch: dict) -> None:
    """Assert the constructed modules really have the sizes of `arch` (guards the patching)."""
    pwe = model.paligemma_with_expert
    lm = pwe.paligemma.model.language_model
    vt = pwe.paligemma.model.vision_tower
    vlm, expert, vision = arch["vlm"], arch["expert"], arch["vision"]
    assert lm.embed_tokens.weight.shape == (vlm["vocab_size"], vlm["width"]), lm.embed_tokens.weight.shape
    assert len(lm.layers) == vlm["depth"]
    a = lm.layers[0].self_attn
    assert a.q_proj.weight.shape == (vlm["num_heads"] * vlm["head_dim"], vlm["width"])
    assert a.k_proj.weight.shape == (vlm["num_kv_heads"] * vlm["head_dim"], vlm["width"])
    assert lm.layers[0].mlp.gate_proj.weight.shape == (vlm["mlp_dim"], vlm["width"])
    ex = pwe.gemma_expert.model
    assert len(ex.layers) == expert["depth"]
    a = ex.layers[0].self_attn
    assert a.q_proj.weight.shape == (expert["num_heads"] * expert["head_dim"], expert["width"])
    assert a.k_proj.weight.shape == (expert["num_kv_heads"] * expert["head_dim"], expert["width"])
    assert ex.layers[0].mlp.gate_proj.weight.shape == (expert["mlp_dim"], expert["width"])
    assert pwe.gemma_expert.lm_head.weight.shape[0] == vlm["vocab_size"]
    emb = vt.vision_model.embeddings
    p = vision["patch_size"]
    assert emb.patch_embedding.weight.shape == (vision["hidden_size"], 3, p, p)
    assert emb.position_embedding.weight.shape[0] == (vision["image_size"] // p) ** 2
    enc = vt.vision_model.encoder
    assert len(enc.layers) == vision["num_hidden_layers"]
    assert enc.layers[0].mlp.fc1.weight.shape == (vision["intermediate_size"], vision["hidden_size"])
    assert enc.layers[0].self_attn.num_heads == vision["num_attention_heads"]
    proj = pwe.paligemma.model.multi_modal_projector.linear
    assert proj.weight.shape == (vlm["width"], vision["hidden_size"])


def make_pi05_config(
    *,
    n_cameras: int,
    image_size: int,
    chunk_size: int,
    max_action_dim: int,
    max_state_dim: int,
    num_inference_steps: int,
    tokenizer_max_length: int,
    dtype: str = "float32",
    state_dim: int = 8,
    action_dim: int = 7,
) -> PI05Config:
    if n_cameras > len(CAMERA_KEYS):
        raise ValueError(f"at most {len(CAMERA_KEYS)} cameras")
    input_features = {
        k: PolicyFeature(type=FeatureType.VISUAL, shape=(3, image_size, image_size)) for k in CAMERA_KEYS[:n_cameras]
    }
    input_features["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(state_dim,))
    output_features = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))}
    return PI05Config(
        input_features=input_features,
        output_features=output_features,
        chunk_size=chunk_size,
        n_action_steps=chunk_size,
        max_action_dim=max_action_dim,
        max_state_dim=max_state_dim,
        num_inference_steps=num_inference_steps,
        image_resolution=(image_size, image_size),
        tokenizer_max_length=tokenizer_max_length,
        dtype=dtype,
        device="cpu",
    )


def build_policy(config: PI05Config, arch: dict, low_mem: bool = False) -> PI05Policy:
    """PI05Policy (lerobot's wrapper; .model is PI05Pytorch) with the sizes of `arch`.

    low_mem: skip torch/HF weight initialisation (minutes at full size) and construct under
    torch default dtype bfloat16 (halves the construction peak, which
    for full size is ~20 GB in f32 because HF builds and discards a throw-away PaliGemma/Gemma
    first); lerobot's precision step then casts to config.dtype. Parameter *values* from
    construction are irrelevant (callers overwrite all of them); the only float buffer whose
    value would change is the Gemma embedding scale, which is reset to sqrt(width) in f32 and
    the rotary inv_freq buffers are checked against an f32 recomputation.
    """
    if config.image_resolution[0] != arch["vision"]["image_size"]:
        raise ValueError("config.image_resolution must equal architecture.vision.image_size")
    prev = torch.get_default_dtype()
    if low_mem:
        torch.set_default_dtype(torch.bfloat16)
    try:
        with patched_sizes(arch), (_no_init_weights() if low_mem else contextlib.nullcontext()):
            policy = PI05Policy(config)
    finally:
        torch.set_default_dtype(prev)
    if low_mem:
        # PI05Pytorch's own heads (action_in/out_proj, time_mlp_*) are created after lerobot's
        # precision cast, i.e. in the default dtype (f32 normally, in lerobot's bf16 mode too).
        for name, mod in policy.model.named_children():
            if name != "paligemma_with_expert":
                mod.to(torch.float32)
        pwe = policy.model.paligemma_with_expert
        emb = pwe.paligemma.model.language_model.embed_tokens
        emb.embed_scale = torch.tensor(emb.scalar_embed_scale, dtype=torch.float32)
        hd = arch["vlm"]["head_dim"]
        ref_inv = 1.0 / (10000.0 ** (torch.arange(0, hd, 2, dtype=torch.int64).to(torch.float32) / hd))
        # lerobot's bfloat16 mode casts the whole model, rotary buffers included: only the
        # float32 build must keep them exactly as an f32 recomputation gives them.
        if config.dtype == "float32":
            for rot in (pwe.paligemma.model.language_model.rotary_emb, pwe.gemma_expert.model.rotary_emb):
                assert rot.inv_freq.dtype == torch.float32 and torch.equal(rot.inv_freq, ref_inv), "rotary buffer"
    check_built_sizes(policy.model, arch)
    policy.eval()
    return policy


def _no_init_weights():
    """transformers' no_init_weights: skip torch/HF weight init (callers overwrite every parameter;
    buffers are computed in __init__, not by the init functions)."""
    from transformers.initialization import no_init_weights

    return no_init_weights()


def config_to_json(config: PI05Config, arch: dict) -> dict:
    """lerobot's own config.json serialisation + our "architecture" key."""
    d = draccus.encode(config, PreTrainedConfig)
    d = json.loads(json.dumps(d))
    d["architecture"] = arch
    return d


def read_checkpoint_config(checkpoint_dir: str | Path) -> tuple[PI05Config, dict]:
    with open(Path(checkpoint_dir) / "config.json") as f:
        d = json.load(f)
    arch = d.pop("architecture", None) or FULL_ARCHITECTURE
    policy_type = d.pop("type")
    config_cls = PreTrainedConfig.get_choice_class(policy_type)
    with tempfile.NamedTemporaryFile("w", delete=False, suffix=".json") as f:
        json.dump(d, f)
        tmp = f.name
    try:
        with draccus.config_type("json"):
            config = draccus.parse(config_cls, tmp, args=[])
    finally:
        os.unlink(tmp)
    return config, arch


class _Name:
    """Stand-in tensor so lerobot's key fix-up logic can be applied to names only."""

    def __init__(self, key):
        self.key = key

    def clone(self):
        return self


def load_reference_model(
    checkpoint_dir: str | Path, dtype: str | None = None, low_mem: bool | None = None
) -> "modeling_pi05.PI05Pytorch":
    """Load a checkpoint dir (config.json incl. "architecture" + model.safetensors) into PI05Pytorch.

    dtype: None -> config.json's dtype; "float32" or "bfloat16" -> lerobot's precision setting
    (bfloat16 keeps vision tower / projector / norms in f32, as lerobot does).
    Key handling = PI05Policy.from_pretrained (lerobot's _fix_pytorch_state_dict_keys, then add the
    "model." prefix where missing, so openpi naming works too), but tensors are streamed one by
    one into the parameters (no second copy of the model in memory) and any missing /
    unexpected key is an error.
    """
    from safetensors import safe_open

    config, arch = read_checkpoint_config(checkpoint_dir)
    if dtype is not None:
        config.dtype = dtype
    config.device = "cpu"
    if low_mem is None:
        low_mem = arch["vlm"]["vocab_size"] * arch["vlm"]["width"] > 50_000_000
    policy = build_policy(config, arch, low_mem=low_mem)
    path = str(Path(checkpoint_dir) / "model.safetensors")
    with safe_open(path, framework="pt") as f:
        names = {k: _Name(k) for k in f.keys()}
        fixed = policy._fix_pytorch_state_dict_keys(names, policy.config)  # noqa: SLF001
        fixed = {k if k.startswith("model.") else f"model.{k}": v for k, v in fixed.items()}
        targets = policy.state_dict(keep_vars=True)
        unexpected = sorted(set(fixed) - set(targets))
        missing = sorted(set(targets) - set(fixed))
        if missing or unexpected:
            raise RuntimeError(f"checkpoint mismatch: missing={missing[:10]} unexpected={unexpected[:10]}")
        with torch.no_grad():
            for k, src in fixed.items():
                t = f.get_tensor(src.key)
                dst = targets[k]
                if tuple(t.shape) != tuple(dst.shape):
                    raise RuntimeError(f"shape mismatch for {k}: file {tuple(t.shape)} model {tuple(dst.shape)}")
                dst.copy_(t)
                del t
    policy.eval()
    return policy.model


_ST_DTYPES = {torch.float32: "F32", torch.bfloat16: "BF16", torch.float16: "F16", torch.int64: "I64", torch.uint8: "U8"}


def save_safetensors_streaming(path: str | Path, tensors: list[tuple[str, torch.Tensor]], dtype: torch.dtype | None):
    """Write a safetensors file one tensor at a time (no full in-memory copy).

    dtype: cast each tensor to this dtype while writing (None: keep).
    Layout matches the safetensors spec (8-byte LE header length, JSON header padded with
    spaces to 8 bytes, tensors in header order).
    """
    header = {}
    offset = 0
    items = []
    for name, t in tensors:
        dt = dtype or t.dtype
        nbytes = t.numel() * torch.empty((), dtype=dt).element_size()
        header[name] = {"dtype": _ST_DTYPES[dt], "shape": list(t.shape), "data_offsets": [offset, offset + nbytes]}
        offset += nbytes
        items.append((name, t, dt))
    hb = json.dumps(header, separators=(",", ":")).encode()
    hb += b" " * ((8 - len(hb) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(hb)))
        f.write(hb)
        for name, t, dt in items:
            c = t.detach().to(dt).contiguous().cpu()
            if dt == torch.bfloat16:
                c = c.view(torch.int16)
            f.write(c.numpy().tobytes())
            del c
