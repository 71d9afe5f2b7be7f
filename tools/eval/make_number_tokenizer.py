"""A small word-level tokenizer in which every state bin 0..255 is ONE token.

Why: π0.5 sees the robot state only as text ("State: 134 66 ...", 256 bins). With the test
tokenizer (crates/preprocess/tests/fixtures/tokenizer.json, one token per digit, like Gemma)
a tiny CPU-trained model has to learn to assemble 2-3 digit tokens into a number before it
can condition on it; after 2000 steps a push policy trained that way still ignored the puck's
x position. With one token per bin, the bin is an embedding lookup. The prompt format, BOS
and padding are unchanged (Gemma traits: <pad>=0, <eos>=1, <bos>=2, <unk>=3, "▁" spaces,
BOS by the post-processor), so lerobot's TokenizerProcessorStep call and `vla`'s tokenizer
code treat it exactly like a real one.

  python tools/eval/make_number_tokenizer.py OUT/tokenizer.json [EXTRA_WORD ...]
  (tools/eval/assets/number_tokenizer.json: no extra words; libero_tokenizer.json: the words
  of libero_spatial's instructions, tools/libero/make_weights.sh)
"""
import sys

from tokenizers import Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers, processors, trainers

SPECIAL = ["<pad>", "<eos>", "<bos>", "<unk>"]
TASK_WORDS = (
    "push puck goal reach open close drawer press button from the top to a door window pick place "
    "put red blue green block cube bowl plate on in into and then of with left right near far "
    "slide turn pull lever handle peg insert stick hammer nail shelf bin basketball soccer coffee "
    "faucet dial sweep assembly disassemble wall"
).split()


def corpus(extra=()):
    words = ["Task", "State", "Action"] + TASK_WORDS + [w for w in extra if w not in TASK_WORDS]
    lines = []
    for i in range(0, 256, 8):
        lines.append("Task: " + " ".join(words) + ", State: " + " ".join(str(j) for j in range(i, i + 8)) + ";\nAction: ")
    return lines


def build(extra=()):
    tok = Tokenizer(models.WordLevel(unk_token="<unk>"))
    tok.normalizer = normalizers.Replace(" ", "▁")
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Metaspace(replacement="▁", prepend_scheme="never", split=True),
        pre_tokenizers.Split(Regex(r"[,;:\n]"), behavior="isolated"),
    ])
    tok.decoder = decoders.Metaspace(replacement="▁", prepend_scheme="never", split=True)
    trainer = trainers.WordLevelTrainer(vocab_size=1000, min_frequency=1, special_tokens=SPECIAL, show_progress=False)
    tok.train_from_iterator(corpus(extra), trainer=trainer)
    for i, s in enumerate(SPECIAL):
        assert tok.token_to_id(s) == i, (s, tok.token_to_id(s))
    tok.post_processor = processors.TemplateProcessing(single="<bos> $A", pair="<bos> $A $B", special_tokens=[("<bos>", 2)])
    for n in range(256):
        assert tok.token_to_id(f"▁{n}") is not None, n
    enc = tok.encode("Task: push the puck to the goal, State: 134 66 0 255;\nAction: ")
    assert "<unk>" not in enc.tokens, enc.tokens
    return tok, enc


if __name__ == "__main__":
    tok, enc = build(sys.argv[2:])
    tok.save(sys.argv[1], pretty=True)
    print(f"wrote {sys.argv[1]} (vocab {tok.get_vocab_size()}); e.g. {enc.tokens}")
