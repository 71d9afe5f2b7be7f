"""How far the evaluation episodes are from the training demonstrations: per task, the distance
from each evaluated episode's starting bowl (and plate) position to the nearest demonstration's.

  python tools/libero/held_out.py --demos /work/data/libero_spatial --write weights/libero-spatial-p50/demos.json
  python tools/libero/held_out.py --demos weights/libero-spatial-p50/demos.json --results tools/libero/results/X

`--write` keeps the demonstrations' starting positions (task, initial state, bowl and plate x-y,
steps) beside the checkpoint, so the comparison needs no demonstration files.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def demo_positions(src: Path) -> list[dict]:
    if src.is_file():
        return json.loads(src.read_text())["demos"]
    out = []
    for f in sorted(src.glob("task*_state*.npz")):
        d = np.load(f)
        out.append({"task": int(d["task"]), "initial_state": int(d["init_state"]), "steps": int(d["steps"]),
                    "akita_black_bowl_1": [round(float(x), 5) for x in d["bowl_xy"]],
                    "plate_1": [round(float(x), 5) for x in d["plate_xy"]]})
    return out


def compare(demos: list[dict], results: Path) -> list[str]:
    res = json.loads((results / "results.json").read_text())
    lines = ["| task | episodes | nearest demo bowl (cm): median, min, max | nearest demo plate (cm): median, min, max |",
             "|---|---|---|---|"]
    by_task: dict[str, dict[int, dict]] = {}
    for key, cell in res["cells"].items():
        task = key.split("|")[0]
        for ep in cell["episodes_data"]:
            if ep.get("start_xy"):
                by_task.setdefault(task, {})[ep["initial_state"]] = ep["start_xy"]
    for task, eps in sorted(by_task.items()):
        tid = int(task.rsplit(":", 1)[1])
        mine = [d for d in demos if d["task"] == tid]
        cols = []
        for obj in ("akita_black_bowl_1", "plate_1"):
            train = np.array([d[obj] for d in mine])
            dist = [100 * float(np.min(np.linalg.norm(train - np.array(e[obj]), axis=1))) for e in eps.values()]
            cols.append(f"{np.median(dist):.1f}, {min(dist):.1f}, {max(dist):.1f}")
        lines.append(f"| {task} | {len(eps)} (states {min(eps)}–{max(eps)}) | " + " | ".join(cols) + " |")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=Path, required=True, help="demonstration folder or a demos.json")
    ap.add_argument("--write", type=Path, help="write the demonstrations' positions to this demos.json")
    ap.add_argument("--results", type=Path, help="a harness results folder to compare")
    a = ap.parse_args()
    demos = demo_positions(a.demos)
    if a.write:
        a.write.write_text(json.dumps({"source": str(a.demos), "demos": demos}, indent=1) + "\n")
        print(f"wrote {a.write}: {len(demos)} demonstrations")
    if a.results:
        print("\n".join(compare(demos, a.results)))


if __name__ == "__main__":
    main()
