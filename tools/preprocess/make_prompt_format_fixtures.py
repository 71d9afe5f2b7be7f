"""Prompt formats other than lerobot >= 0.5's, each made by its producer's own code:

- openpi `PaligemmaTokenizer.tokenize` (src/openpi/models/tokenizer.py), with and without
  the state (`discrete_state_input=True` / `False`, the latter is `pi05_libero`), on the
  PaliGemma-like SentencePiece model spm/bpe_paligemma.model. openpi imports jax and orbax
  at module level, which do not install here, so the function's source is taken from the
  file with `ast` and executed as it is, with the SentencePiece processor openpi builds.
- lerobot 0.4.4 `Pi05PrepareStateTokenizerProcessorStep.__call__` (state padded to
  `max_state_dim` before binning) and its `pad_vector`, likewise taken from the 0.4.4 wheel
  (it cannot be installed beside 0.6.1), then tokenized exactly as lerobot's
  TokenizerProcessorStep calls transformers on tests/fixtures/tokenizer.json.

Writes crates/preprocess/tests/fixtures/prompt_formats.json.

Run (venv: lerobot 0.6.1 + sentencepiece==0.2.1):
  git -C /work/.mirror/Physical-Intelligence+openpi/repo show HEAD:src/openpi/models/tokenizer.py > /tmp/openpi_tokenizer.py
  pip download lerobot==0.4.4 --no-deps -d /tmp/lr044 && (cd /tmp/lr044 && unzip -o -q lerobot-0.4.4-*.whl 'lerobot/*')
  python tools/preprocess/make_prompt_format_fixtures.py --openpi-tokenizer /tmp/openpi_tokenizer.py \
      --lerobot-044 /tmp/lr044/lerobot
"""
import argparse
import ast
import json
import logging
from copy import deepcopy
from pathlib import Path

import numpy as np
import sentencepiece
import torch
import torch.nn.functional as F
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor import ProcessorStep
from lerobot.utils.constants import OBS_STATE

FIX = Path(__file__).resolve().parents[2] / "crates/preprocess/tests/fixtures"

CASES = [
    ("pick up the red block", [0.0, -1.0, 1.0, 0.5, -0.5, 0.99, -0.999, 0.0078125]),
    ("  put_the cup\non the plate  ", [0.25, -0.25, 0.75]),
    ("open the drawer", [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, -0.9, -0.1, 0.33]),
    ("café naïve über straße 拿起 红色 方块", [-0.6, 0.6]),
    ("Task: stack\tthe blocks 12 34", [0.5]),
    ("move the arm to the left corner and then push the button near the far side of the table " * 3,
     [0.01 * i for i in range(20)]),
]


def source_of(path: Path, *names: str) -> str:
    """The source of the named top-level function, or Class.method, in `path`."""
    tree = ast.parse(path.read_text())
    text = path.read_text()
    nodes = tree.body
    node = None
    for name in names:
        node = next(n for n in nodes if getattr(n, "name", None) == name)
        nodes = getattr(node, "body", [])
    import textwrap
    return textwrap.dedent(ast.get_source_segment(text, node))


def openpi_cases(openpi_file: Path, max_len: int):
    namespace = {"np": np, "logging": logging}
    exec(source_of(openpi_file, "PaligemmaTokenizer", "tokenize"), namespace)
    tokenize = namespace["tokenize"]

    class Tok:  # what PaligemmaTokenizer.__init__ builds, with our model file
        _max_len = max_len
        _tokenizer = sentencepiece.SentencePieceProcessor(model_file=str(FIX / "spm/bpe_paligemma.model"))

    class Uncut(Tok):  # the same call without a length limit, to tell if it cut
        _max_len = 10**6

    out = []
    for task, state in CASES:
        for with_state in (True, False):
            s = np.asarray(state, dtype=np.float32) if with_state else None
            tokens, mask = tokenize(Tok(), task, s)
            full = int(np.sum(tokenize(Uncut(), task, s)[1]))
            out.append({
                "producer": "openpi", "format": "pi05" if with_state else "task-only",
                "task": task, "state": state, "max_len": max_len,
                "tokens": [int(t) for t in tokens], "mask": [bool(m) for m in mask],
                "truncated": full > max_len,
            })
    return out


def lerobot_044_cases(lerobot_dir: Path, max_len: int, max_state_dim: int):
    from transformers import PreTrainedTokenizerFast

    namespace = {"F": F, "torch": torch}
    exec(source_of(lerobot_dir / "policies/pi05/modeling_pi05.py", "pad_vector"), namespace)
    call_ns = {"np": np, "deepcopy": deepcopy, "TransitionKey": TransitionKey, "OBS_STATE": OBS_STATE,
               "EnvTransition": EnvTransition,
               "pad_vector": namespace["pad_vector"]}
    exec(source_of(lerobot_dir / "policies/pi05/processor_pi05.py",
                   "Pi05PrepareStateTokenizerProcessorStep", "__call__"), call_ns)

    class Step(ProcessorStep):  # the 0.4.4 dataclass's fields, its __call__
        __call__ = call_ns["__call__"]

        def __init__(self):
            self.max_state_dim = max_state_dim
            self.task_key = "task"

        def transform_features(self, features):
            return features

    tok = PreTrainedTokenizerFast(tokenizer_file=str(FIX / "tokenizer.json"), pad_token="<pad>",
                                  bos_token="<bos>", eos_token="<eos>", unk_token="<unk>")
    out = []
    for task, state in CASES:
        tr = {TransitionKey.OBSERVATION: {OBS_STATE: torch.tensor([state], dtype=torch.float32)},
              TransitionKey.COMPLEMENTARY_DATA: {"task": [task]}}
        prompt = Step()(tr)[TransitionKey.COMPLEMENTARY_DATA]["task"][0]
        enc = tok(prompt, max_length=max_len, truncation=True, padding="max_length",
                  padding_side="right", return_tensors="pt")
        full = len(tok(prompt)["input_ids"])
        out.append({
            "producer": "lerobot-0.4", "format": "pi05-padded-state", "max_state_dim": max_state_dim,
            "task": task, "state": state, "max_len": max_len, "full_prompt": prompt,
            "tokens": enc["input_ids"][0].tolist(),
            "mask": enc["attention_mask"][0].to(torch.bool).tolist(),
            "truncated": full > max_len,
        })
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--openpi-tokenizer", type=Path, required=True)
    ap.add_argument("--lerobot-044", type=Path, required=True, help="the 0.4.4 wheel's lerobot/ folder")
    args = ap.parse_args()
    cases = openpi_cases(args.openpi_tokenizer, 96) + lerobot_044_cases(args.lerobot_044, 160, 32)
    (FIX / "prompt_formats.json").write_text(json.dumps(cases, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {len(cases)} cases")


if __name__ == "__main__":
    main()
