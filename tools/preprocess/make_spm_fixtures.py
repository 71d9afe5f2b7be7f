"""Train the small SentencePiece models committed under
crates/preprocess/tests/fixtures/spm/ and record what the Python
`sentencepiece` library's `encode(text, out_type=int)` gives for each test
string, so the Rust reader can be checked id for id.

Why: openpi loads PaliGemma's tokenizer as `paligemma_tokenizer.model`, which
can't be downloaded here. `bpe_paligemma.model` copies its traits as far as
the trainer allows: BPE, byte_fallback, split_digits, identity normalization,
add_dummy_prefix, no whitespace collapsing, whitespace-only pieces, Gemma's
special ids (<pad>=0 <eos>=1 <bos>=2 <unk>=3), user-defined and control
symbols. The other models are the same vocabulary with one spec flag flipped
(edited in the ModelProto, so the Rust side must honour the flag itself), plus
models without byte fallback and a unigram one, to cover every code path.

It also reads ../prompts.json (tools/preprocess/make_fixtures.py) to record
openpi's BOS + pad/truncate prompt tokens through bpe_paligemma.model.

Run (venv with sentencepiece==0.2.1 and protobuf):
  /work/venv/sp/bin/python tools/preprocess/make_spm_fixtures.py
With `--nfkc DIR` it writes to DIR instead, adding models with the real
nmt_nfkc / nmt_nfkc_cf charsmaps (~250 KB each, too big to commit); check them
with `VLA_SPM_FIXTURES=DIR cargo test -p vla-preprocess --test sentencepiece`.
Deterministic: fixed corpus, one trainer thread, fixed random seed.
"""
import io
import json
import random
import sys
import tempfile
from pathlib import Path

import sentencepiece as spm
from sentencepiece import sentencepiece_model_pb2 as pb

FIXTURES = Path(__file__).resolve().parents[2] / "crates/preprocess/tests/fixtures"

USER = ["<loc0001>", "<loc0002>", "<seg>", "Task:", "🤖"]
CONTROL = ["<ctrl7>"]

WORDS = (
    "pick up the red blue green yellow black white block cube cup bowl plate mug bottle "
    "put place it in on into onto left right top bottom drawer cabinet shelf table "
    "open close push pull slide turn rotate stack grasp release move to towel "
    "fold wipe pour water sponge microwave stove oven door handle knob button "
    "State Action and then of a an with from near far small large corner robot arm "
    "café naïve résumé über straße 拿起 红色 方块 杯子 放在 桌子 上 ロボット つかむ"
).split()


def corpus():
    lines = []
    n = len(WORDS)
    for i in range(600):
        sent = " ".join(WORDS[(i * 7 + j * 13) % n] for j in range(3 + i % 9))
        state = " ".join(str((i * 31 + k * 17) % 256) for k in range(1 + i % 8))
        lines.append(f"Task: {sent}, State: {state}; Action: ")
        lines.append(sent.capitalize() + "." + " " * (i % 4))
        if i % 5 == 0:
            lines.append("  " + sent + "\t" + sent)
    return lines


def train(**kw):
    buf = io.BytesIO()
    args = dict(
        sentence_iterator=iter(corpus()),
        model_writer=buf,
        vocab_size=700,
        num_threads=1,
        character_coverage=0.995,
        pad_id=0,
        eos_id=1,
        bos_id=2,
        unk_id=3,
        user_defined_symbols=USER,
        control_symbols=CONTROL,
        split_digits=True,
        normalization_rule_name="identity",
        add_dummy_prefix=True,
        remove_extra_whitespaces=False,
        allow_whitespace_only_pieces=True,
        minloglevel=2,
    )
    args.update(kw)
    spm.SentencePieceTrainer.train(**args)
    return buf.getvalue()


def edited(blob, edit):
    m = pb.ModelProto()
    m.ParseFromString(blob)
    edit(m)
    return m.SerializeToString()


def mark_unused(m):
    # Every 11th merged (multi-char NORMAL) piece becomes UNUSED: the encoder
    # may still merge through it but must split it back into its parts.
    k = 0
    for p in m.pieces:
        if p.type == pb.ModelProto.SentencePiece.NORMAL and len(p.piece) > 1:
            k += 1
            if k % 11 == 0:
                p.type = pb.ModelProto.SentencePiece.UNUSED


def add_pieces(m):
    # Pieces the trainer would not make, to pin down merge-order details:
    # "et" at +0.0 ties with the first merge "te" at -0.0 (the reference's
    # float `<` sees them equal, so the leftmost pair wins); "ee" ties with an
    # existing score; "▁<seg>" would swallow a user-defined symbol if frozen
    # symbols were merged.
    scores = {p.piece: p.score for p in m.pieces}
    for piece, score in [("et", 0.0), ("ee", scores["▁p"]), ("▁<seg>", 5.0), ("<seg>p", 5.0)]:
        m.pieces.add(piece=piece, score=score, type=pb.ModelProto.SentencePiece.NORMAL)


# A tiny custom normalization rule set (nmt_nfkc's compiled map is ~240 KB):
# overlapping keys ("f" / "fi"), expansion, deletion, rules to and from space.
RULES_TSV = """41\t61
66\t46
66 69\tFB01
E9\t65 301
3000\t20
9\t20
20 20 20\t20
200B
FF21\t41
2460\t31 30
"""


def train_with_rules(**kw):
    with tempfile.NamedTemporaryFile("w", suffix=".tsv", delete=False) as f:
        f.write(RULES_TSV)
    blob = train(normalization_rule_name="", normalization_rule_tsv=f.name,
                 remove_extra_whitespaces=True, **kw)
    Path(f.name).unlink()

    # The trainer records the (random) TSV path; drop it so reruns give the same bytes.
    def forget_path(m):
        m.normalizer_spec.ClearField("normalization_rule_tsv")

    return edited(blob, forget_path)


def nfkc_models():
    # The trainers' real NFKC rules (remove_extra_whitespaces as their default).
    return {
        "bpe_nmt_nfkc": train(model_type="bpe", byte_fallback=True,
                              normalization_rule_name="nmt_nfkc", remove_extra_whitespaces=True),
        "unigram_nmt_nfkc_cf": train(model_type="unigram", byte_fallback=True, vocab_size=400,
                                     normalization_rule_name="nmt_nfkc_cf", remove_extra_whitespaces=True),
        "unigram_nmt_nfkc_no_fallback": train(model_type="unigram", byte_fallback=False, vocab_size=200,
                                              normalization_rule_name="nmt_nfkc"),
    }


def models():
    base = train(model_type="bpe", byte_fallback=True)

    def collapse(m):
        m.normalizer_spec.remove_extra_whitespaces = True
        mark_unused(m)

    def no_prefix(m):
        m.normalizer_spec.add_dummy_prefix = False

    def suffix(m):
        m.trainer_spec.treat_whitespace_as_suffix = True

    def no_escape(m):
        m.normalizer_spec.escape_whitespaces = False

    uni = train(model_type="unigram", byte_fallback=True, vocab_size=520)
    return {
        "bpe_paligemma": base,
        "bpe_collapse_unused": edited(base, collapse),
        "bpe_no_prefix": edited(base, no_prefix),
        "bpe_ws_suffix": edited(base, suffix),
        "bpe_no_escape": edited(base, no_escape),
        "bpe_added_pieces": edited(base, add_pieces),
        "bpe_no_fallback": train(model_type="bpe", byte_fallback=False, vocab_size=400),
        "unigram": uni,
        "unigram_unused": edited(uni, mark_unused),
        "bpe_charsmap": train_with_rules(model_type="bpe", byte_fallback=True),
        "unigram_charsmap": train_with_rules(model_type="unigram", byte_fallback=True, vocab_size=520),
        "unigram_no_fallback": train(model_type="unigram", byte_fallback=False, vocab_size=300),
    }


def texts():
    fixed = [
        "",
        " ",
        "  ",
        "\t",
        "\n",
        " \n ",
        "pick up the red cube",
        " pick up the red cube",
        "pick up the red cube ",
        "  pick   up\tthe  red\n\ncube  ",
        "Task: pick up the cup, State: 0 12 128 255;\nAction: ",
        "Task: put the 拿起 红色 方块, State: 7 77 177;\nAction: ",
        "1234567890",
        "3.14159 and -42 and 1e10",
        "café naïve résumé über straße",
        "cafe\u0301 (combining accent)",
        "拿起红色方块放在桌子上",
        "ロボットがつかむ",
        "한국어 텍스트",
        "Привет, мир",
        "مرحبا بالعالم",
        "emoji 🤖🦾👍🏽 👨‍👩‍👧 🇯🇵",
        "🤖",
        "🤖🤖",
        "<loc0001><loc0002> <seg>",
        "<loc0001>pick<seg>up",
        "a<loc0001",
        "Task:Task: Task :",
        "<ctrl7> is a control symbol, typed as text",
        "<s> </s> <pad> <unk> <0x41>",
        "unseen chars: ₿ ∮ ⅞ ℵ 𝔸 ☃ ✓",
        "\u00a0non-breaking\u3000ideographic space",
        "zero\u200bwidth\u200djoiner",
        "\u0000nul and \u0001 ctrl and \u007f del",
        "tab\tseparated\tvalues",
        "line1\nline2\r\nline3\r",
        "    leading four",
        "trailing four    ",
        "a  b   c    d",
        "ǅ ǈ ß ẞ ﬁ ﬀ Ⅻ ①",
        "ＡＢＣ１２３ full width",
        "tet ete tetete eee",
        "fi fish fifty Af ff",
        "Ａ①② x\u200by A\tB   C\u3000D    E",
        "  \t \u3000 leading and trailing \t ",
        "<seg>pick <seg> x<seg>",
        "Å Å Å ﬃ ℌ ㍿ ½ ｶﾞ \u2000\u2003x\u0085\u2028",
        "e\u0301 é é\u0301 \x01\x02\x1f",
        "x" * 60,
        "the" * 20,
        " ".join(WORDS),
    ]
    rng = random.Random(1234)
    atoms = WORDS + [
        " ", " ", "  ", "\t", "\n", "0", "7", "42", "255", ",", ".", ";", ":", "-",
        "é", "ü", "ñ", "漢", "字", "🤖", "🦾", "₿", "∮", "<seg>", "<loc0001>", "<ctrl7>",
        "\u00a0", "Ω", "ж", "ا", "ก", "😀",
    ]
    rand = []
    for i in range(360):
        k = rng.randint(1, 14)
        parts = [rng.choice(atoms) for _ in range(k)]
        sep = rng.choice(["", " ", " ", "  "])
        s = sep.join(parts)
        if i % 7 == 0:
            s = " " + s
        if i % 9 == 0:
            s = s + " "
        rand.append(s)
    return fixed + rand


def openpi_tokenize(sp, full_prompt, max_len):
    # openpi PaligemmaTokenizer.tokenize after the prompt is formatted:
    # BOS + ids, right-padded with 0 (mask False) or cut to max_len.
    tokens = sp.encode(full_prompt, add_bos=True)
    if len(tokens) < max_len:
        pad = max_len - len(tokens)
        return tokens + [0] * pad, [True] * len(tokens) + [False] * pad, False
    return tokens[:max_len], [True] * max_len, len(tokens) > max_len


def prompt_cases(blob):
    # Same tasks/states as the HF-tokenizer prompt fixture, so the Rust test
    # drives PromptTokenizer::encode end to end through the .model.
    sp = spm.SentencePieceProcessor(model_proto=blob)
    src = json.loads((FIXTURES / "prompts.json").read_text())
    out = []
    for c in src:
        tokens, mask, truncated = openpi_tokenize(sp, c["full_prompt"], c["max_len"])
        out.append({"task": c["task"], "state": c["state"], "max_len": c["max_len"],
                    "tokens": tokens, "mask": mask, "truncated": truncated})
    return out


def main():
    if sys.argv[1:2] == ["--nfkc"] and len(sys.argv) == 3:
        out = Path(sys.argv[2])
        ms = {**models(), **nfkc_models()}
    elif len(sys.argv) == 1:
        out = FIXTURES / "spm"
        ms = models()
    else:
        sys.exit(f"usage: {sys.argv[0]} [--nfkc DIR]")
    out.mkdir(parents=True, exist_ok=True)
    cases = texts()
    ids = {}
    for name, blob in ms.items():
        (out / f"{name}.model").write_bytes(blob)
        sp = spm.SentencePieceProcessor(model_proto=blob)
        ids[name] = {
            "bos_id": sp.bos_id(),
            "eos_id": sp.eos_id(),
            "pad_id": sp.pad_id(),
            "unk_id": sp.unk_id(),
            "vocab_size": sp.get_piece_size(),
            "ids": [sp.encode(t, out_type=int) for t in cases],
        }
    fixture = {
        "sentencepiece_version": spm.__version__,
        "texts": cases,
        "models": ids,
        "prompts_bpe_paligemma": prompt_cases(ms["bpe_paligemma"]),
    }
    (out / "cases.json").write_text(json.dumps(fixture, ensure_ascii=False, separators=(",", ":")) + "\n")
    sizes = ", ".join(f"{n} {len(b)} B" for n, b in ms.items())
    print(f"wrote {len(cases)} cases for {len(ms)} models to {out} ({sizes})")


if __name__ == "__main__":
    main()
