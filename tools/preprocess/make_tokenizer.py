"""Build the small stand-in PaliGemma tokenizer committed at
crates/preprocess/tests/fixtures/tokenizer.json.

Why: the real PaliGemma tokenizer can't be downloaded here, but the Rust code
must load a real HF `tokenizer.json` through the same code path. This one copies
the Gemma traits that matter to the pi0.5 prompt: <pad>=0, <eos>=1, <bos>=2,
<unk>=3, SentencePiece-style "▁" spaces, one token per digit, and BOS added by
the post-processor template (that is how the HF Gemma tokenizer adds BOS when
lerobot calls it with the default add_special_tokens=True). No EOS is added.

Run with a venv whose `tokenizers` matches the Rust crate (0.22.x), e.g.
  /work/venv/openpi/bin/python tools/preprocess/make_tokenizer.py
Deterministic: same corpus, same trainer settings -> same file.
"""
from pathlib import Path

from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, processors, trainers

OUT = Path(__file__).resolve().parents[2] / "crates/preprocess/tests/fixtures/tokenizer.json"

SPECIAL = ["<pad>", "<eos>", "<bos>", "<unk>"]

WORDS = (
    "pick up the red blue green yellow black white block cube cup bowl plate mug bottle "
    "put place it in on into onto the left right top bottom drawer cabinet shelf table "
    "open close push pull slide turn rotate stack unstack grasp release move to towel "
    "fold unfold wipe pour water sponge microwave stove oven door handle knob button "
    "Task State Action and then of a an with from near far small large middle corner "
    "robot arm gripper please carefully slowly quickly"
).split()


def corpus():
    # A fixed, varied corpus: sentences made of the words above plus prompts
    # shaped like the real pi0.5 input, so merges for "Task:", "State:" exist.
    lines = []
    n = len(WORDS)
    for i in range(400):
        sent = " ".join(WORDS[(i * 7 + j * 13) % n] for j in range(3 + i % 9))
        state = " ".join(str((i * 31 + k * 17) % 256) for k in range(1 + i % 8))
        lines.append(f"Task: {sent}, State: {state};\nAction: ")
        lines.append(sent.capitalize() + ".")
    return lines


def main():
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    # Gemma's tokenizer.json turns spaces into "▁" and never prepends one.
    tok.normalizer = normalizers.Replace(" ", "▁")
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Metaspace(replacement="▁", prepend_scheme="never", split=True),
            pre_tokenizers.Digits(individual_digits=True),
        ]
    )
    tok.decoder = decoders.Metaspace(replacement="▁", prepend_scheme="never", split=True)
    trainer = trainers.BpeTrainer(
        vocab_size=700,
        min_frequency=2,
        special_tokens=SPECIAL,
        initial_alphabet=list("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789.,;:!?-'\"()\n▁"),
        show_progress=False,
    )
    tok.train_from_iterator(corpus(), trainer=trainer)
    for i, s in enumerate(SPECIAL):
        assert tok.token_to_id(s) == i, (s, tok.token_to_id(s))
    tok.post_processor = processors.TemplateProcessing(
        single="<bos> $A", pair="<bos> $A $B", special_tokens=[("<bos>", 2)]
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tok.save(str(OUT), pretty=True)
    print(f"wrote {OUT} (vocab {tok.get_vocab_size()})")


if __name__ == "__main__":
    main()
