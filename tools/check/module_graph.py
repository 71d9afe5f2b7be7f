#!/usr/bin/env python3
"""Who imports whom inside each crate, and any import circle.

    python3 tools/check/module_graph.py            # prints circles (exit 1) or "no import circle"
    python3 tools/check/module_graph.py --edges    # also every module -> module edge

A module is a file under crates/*/src (mod.rs and lib.rs stand for their folder). An edge
A -> B means A names an item of B: `use crate::b::…`, `crate::b::…` in code, `super::…`
(`super` resolved to the parent module), or `use b::…` / `b::…` for A's own child module b.
Test modules (`tests.rs`, code after `#[cfg(test)]`) are left out: they exist to reach in.
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def module_of(src: Path, path: Path) -> tuple:
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return tuple(parts)


def resolve(known: set, start: tuple) -> tuple:
    """The longest known module that is a prefix of `start`."""
    for n in range(len(start), -1, -1):
        if start[:n] in known:
            return start[:n]
    return ()


def crate_edges(src: Path):
    files = {module_of(src, p): p for p in src.rglob("*.rs") if p.name != "tests.rs"}
    known = set(files)
    edges = set()
    for module, path in files.items():
        text = path.read_text()
        text = text.split("#[cfg(test)]")[0]
        text = re.sub(r"//.*", "", text)
        for m in re.finditer(r"\b(crate|super|self)((?:::\w+)+)", text):
            head, rest = m.group(1), [p for p in m.group(2).split("::") if p]
            if head == "crate":
                base = ()
            elif head == "super":
                base = module[:-1]
                while rest and rest[0] == "super":
                    base, rest = base[:-1], rest[1:]
            else:
                base = module
            target = resolve(known, base + tuple(rest))
            if target != module and not (head == "crate" and target == () and module == ()):
                edges.add((module, target))
        # A parent naming its own child: `use child::…` or `child::item` with `mod child;`.
        children = set(re.findall(r"^\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;", text, re.M))
        for child in children:
            if re.search(rf"(?<![\w:]){child}::", text):
                edges.add((module, module + (child,)))
    return edges


def cycles(edges):
    graph = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
    found, state, stack = [], {}, []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                found.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return found


def name(crate, module):
    return "::".join((crate,) + module)


def main():
    show = "--edges" in sys.argv
    bad = 0
    for src in sorted(ROOT.glob("crates/*/src")) + [ROOT / "benches/src"]:
        crate = src.parent.name
        edges = crate_edges(src)
        if show:
            for a, b in sorted(edges):
                print(f"{name(crate, a)} -> {name(crate, b)}")
        for cycle in cycles(edges):
            bad += 1
            print("import circle: " + " -> ".join(name(crate, m) for m in cycle))
    if not bad:
        print("no import circle")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
