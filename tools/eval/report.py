"""Tables and plots from a harness results.json (tools/eval/harness.py writes it).

  python tools/eval/report.py RESULTS_DIR     -> RESULTS_DIR/report.md, static_curve.png, horizons.png
  python tools/eval/report.py --combine DIR…   -> one success table over several runs (stdout)

report.md: (1) success per strategy and task (the paper's main / more-baselines tables),
(2) the static-horizon curve, (3) horizon distributions of the adaptive strategies,
(4) AutoHorizon vs the static e nearest its mean horizon (paper Tab. "Nearest Static Oracle"),
(5) for `--probe` runs, whether the chosen horizon marks where the chunk stops matching the
scripted expert (error inside vs after the horizon, by index, rank correlation).
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

NEAR_M = 0.05  # hand-to-object distance under which a chunk counts as requested in contact


def _static_e(s):
    m = re.fullmatch(r"static:(\d+)", s)
    return int(m.group(1)) if m else None


def _pct(sm):
    return f"{100 * sm['success_rate']:.0f} ± {100 * sm['success_se']:.0f} ({sm['successes']}/{sm['episodes']})"


def write_report(out: Path) -> str:
    res = json.loads((out / "results.json").read_text())
    meta, cells = res["meta"], res["cells"]
    tasks = meta["tasks"]
    strategies = [s for s in meta["strategies"] if any(f"{t}|{s}" in cells for t in tasks)]
    latency = meta.get("latency_ticks", 0)
    protocol = (f"synchronous inference latency {latency} ticks a chunk (arm held, counted in the budget)"
                if latency else "instant inference")
    if meta.get("probe"):
        protocol += "; probe: every chunk executed whole"
    if meta.get("async_delay") is not None:
        protocol = (f"asynchronous execution: the arm keeps executing while a chunk is computed, a reply "
                    f"arrives ceil(round trip / 12.5 ms) + {meta['async_delay']} ticks after its request")
    if meta.get("machine"):
        mc = meta["machine"]
        protocol += (f"; {mc.get('Model name', '?')} (family {mc.get('CPU family', '?')} model {mc.get('Model', '?')}; "
                     f"{' '.join(mc.get('simd', [])) or 'no AVX2/AVX-512/AMX'}), {meta.get('date_utc', '?')} UTC, "
                     f"commit {meta.get('commit', '?')}")
    held = (f"Held-out: {meta['held_out']}; " if meta.get("held_out")  # LIBERO: fixed initial states
            else f"Held-out positions: env seeds {meta['eval_seed_base']}+episode; ")
    lines = [f"# Closed-loop results: `{meta['model']}` (chunk p = {meta['chunk']})", "",
             f"Command: `{meta['command']}`  ", held +
             f"max {meta['max_steps']} steps; server noise seed {meta['server_seed']}; {protocol}.", "",
             "## Success rate (%, ± binomial standard error, successes/episodes)", "",
             "| strategy | " + " | ".join(tasks) + " | mean |", "|---|" + "---|" * (len(tasks) + 1)]
    for s in strategies:
        row, rates = [], []
        for t in tasks:
            c = cells.get(f"{t}|{s}")
            if c and "summary" in c:
                row.append(_pct(c["summary"]))
                rates.append(c["summary"]["success_rate"])
            else:
                row.append("–")
        lines.append(f"| `{s}` | " + " | ".join(row) + f" | {100 * np.mean(rates):.0f} |" if rates else " | – |")
    lines += ["", "## Per cell", "",
              "| task | strategy | success | mean e | chunks/ep | steps/ep | steps to success | server infer ms | round trip ms | ‖v‖ mean | jerk mean |"
              + (" stalled ticks/ep |" if latency else ""),
              "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if latency else "")]
    for t in tasks:
        for s in strategies:
            c = cells.get(f"{t}|{s}")
            if not c or "summary" not in c:
                continue
            sm = c["summary"]
            sts = f"{sm['steps_to_success_mean']:.1f}" if sm["steps_to_success_mean"] is not None else "–"
            lines.append(f"| {t} | `{s}` | {_pct(sm)} | {sm['horizon_mean']:.2f} | {sm['chunks_mean']:.1f} | "
                         f"{sm['steps_mean']:.1f} | {sts} | {sm['infer_ms_mean'] or 0:.1f} | {sm['rtt_ms_mean']:.1f} | "
                         f"{sm['vel_mean']:.3f} | {sm['jerk_mean']:.1f} |"
                         + (f" {sm.get('stall_ticks_mean', 0):.1f} |" if latency else ""))
    # AutoHorizon vs nearest static
    lines += ["", "## AutoHorizon vs the static e nearest its mean horizon", "",
              "| task | AutoHorizon mean e (m) | AutoHorizon | nearest static e | static success | best static (e) |",
              "|---|---|---|---|---|---|"]
    statics = sorted([(e, s) for s in strategies if (e := _static_e(s)) is not None])
    for t in tasks:
        a = cells.get(f"{t}|autohorizon")
        if not a or "summary" not in a or not statics:
            continue
        m = a["summary"]["horizon_mean"]
        avail = [(e, s) for e, s in statics if f"{t}|{s}" in cells and "summary" in cells[f"{t}|{s}"]]
        if not avail:
            continue
        e_near, s_near = min(avail, key=lambda es: (abs(es[0] - m), es[0]))
        best = max(avail, key=lambda es: cells[f"{t}|{es[1]}"]["summary"]["success_rate"])
        lines.append(f"| {t} | {m:.2f} | {_pct(a['summary'])} | {e_near} | {_pct(cells[f'{t}|{s_near}']['summary'])} | "
                     f"{_pct(cells[f'{t}|{best[1]}']['summary'])} (e={best[0]}) |")
    lines += ["", "## Horizon distributions (per chunk)", "",
              f"Near / far: chunks requested with the hand within / beyond {NEAR_M * 100:.0f} cm of the object "
              "(the paper: horizons shorten when the robot interacts, lengthen in free motion).", "",
              "| task | strategy | mean | median | p10 | p90 | min | max | mean near (chunks) | mean far (chunks) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    dists = {}
    for t in tasks:
        for s in strategies:
            if _static_e(s) is not None:
                continue
            c = cells.get(f"{t}|{s}")
            if not c:
                continue
            hs = np.array([h for e in c["episodes_data"] for h in e["horizons"]])
            if not len(hs):
                continue
            dists[(t, s)] = hs
            pairs = [(h, d) for e in c["episodes_data"] for h, d in zip(e["horizons"], e.get("hand_object_m", []))]
            near = [h for h, d in pairs if d < NEAR_M]
            far = [h for h, d in pairs if d >= NEAR_M]
            split = lambda g: f"{np.mean(g):.2f} ({len(g)})" if g else "–"  # noqa: E731
            lines.append(f"| {t} | `{s}` | {hs.mean():.2f} | {np.median(hs):.0f} | {np.percentile(hs, 10):.0f} | "
                         f"{np.percentile(hs, 90):.0f} | {hs.min()} | {hs.max()} | {split(near)} | {split(far)} |")
    if meta.get("probe"):
        lines += _probe_section(tasks, strategies, cells, meta["chunk"])
    if meta.get("async_delay") is not None:
        lines += _async_section(tasks, strategies, cells, meta["async_delay"])
    _plots(out, tasks, statics, cells, dists, meta["chunk"])
    lines += ["", "![static-horizon curve](static_curve.png)", "", "![horizon distributions](horizons.png)", ""]
    text = "\n".join(lines)
    (out / "report.md").write_text(text)
    print(text)
    return text


ASYNC_HEAD = ("| success | steps to success | chunks/ep | mean e | delay ticks: mean (wall + injected), max | late ticks/ep | "
              "chunks late | velocity jump mean (p90) | jerk mean |")


def async_row(sm: dict, injected: int | None) -> str:
    """One row of the asynchronous table (summary of one cell); also used for synchronous cells
    (no late ticks or switch jumps there: the arm stalls instead, `stall_ticks`)."""
    sts = f"{sm['steps_to_success_mean']:.1f}" if sm["steps_to_success_mean"] is not None else "–"
    if "late_ticks_mean" in sm:
        wall = sm["wall_ticks_mean"] or 0
        delay = f"{sm['delay_mean']:.1f} ({wall:.1f} + {injected}), max {sm['delay_max']}"
        late = f"{sm['late_ticks_mean']:.1f}"
        frac = f"{100 * sm['late_chunk_frac']:.0f} %"
        vj = sm["velocity_jump_mean"]
        jump = f"{vj:.3f} ({sm['velocity_jump_p90']:.3f})" if vj is not None else "–"
    else:
        delay = f"stall {injected}"
        late, frac, jump = f"(stalled {sm.get('stall_ticks_mean', 0):.1f})", "–", "–"
    return (f"{_pct(sm)} | {sts} | {sm['chunks_mean']:.1f} | {sm['horizon_mean']:.2f} | {delay} | {late} | {frac} | "
            f"{jump} | {sm['jerk_mean']:.1f} |")


def _async_section(tasks, strategies, cells, injected):
    lines = ["", "## Asynchronous execution: late ticks and the switch", "",
             "Cell `SERVER_STRATEGY+OVERLAP/TRIGGER`. delay: ticks from request to merge, the measured round "
             "trip in 12.5 ms ticks plus the injected D (warm-start chunk excluded). late ticks: the queue "
             "ran dry and the arm held its pose. velocity jump at the switch: ‖x[a] − 2x[a−1] + x[a−2]‖ "
             "over the 4 action dimensions, x[t] the action executed at tick t, a the arrival tick.", "",
             "| task | cell " + ASYNC_HEAD, "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in tasks:
        for s in strategies:
            c = cells.get(f"{t}|{s}")
            if c and "summary" in c and "late_ticks_mean" in c["summary"]:
                lines.append(f"| {t} | `{s}` | " + async_row(c["summary"], injected))
    return lines


def async_table(dirs: list[Path]) -> str:
    """Synchronous (--latency D) and asynchronous (--async-delay D) runs in one table."""
    lines = ["| task | D | protocol | cell " + ASYNC_HEAD, "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in dirs:
        r = json.loads((d / "results.json").read_text())
        m = r["meta"]
        D = m["async_delay"] if m.get("async_delay") is not None else m.get("latency_ticks", 0)
        proto = "async" if m.get("async_delay") is not None else ("sync" if D else "instant")
        for t in m["tasks"]:
            for s in m["strategies"]:
                c = r["cells"].get(f"{t}|{s}")
                if c and "summary" in c:
                    lines.append(f"| {t} | {D} | {proto} | `{s}` | " + async_row(c["summary"], D))
    text = "\n".join(lines)
    print(text)
    return text


def _ranks(x):
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(len(x))
    for v in np.unique(x):  # ties share their mean rank
        r[x == v] = r[x == v].mean()
    return r


def spearman(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or x.std() == 0 or y.std() == 0:
        return float("nan")
    return float(np.corrcoef(_ranks(x), _ranks(y))[0, 1])


def _probe_section(tasks, strategies, cells, p):
    lines = ["", "## Probe: does the horizon mark where the chunk stops matching the expert?", "",
             "Every chunk executed whole; err = ‖a − expert(s)‖ of each executed action at the state it "
             "ran in (Meta-World's scripted policy, actions clipped to [−1, 1]). Only full chunks (the "
             "episode did not end inside them). ρ: Spearman rank correlation over chunks.", "",
             "Error grows with the index whatever h is, so the same split with the horizons shuffled "
             "across chunks (seed 0) is the control: h carries information about its own chunk only "
             "where its gap (after − before) beats the shuffled one.", "",
             "| task | strategy | chunks | mean h | err before h | err from h on | gap, h shuffled | "
             "ρ(h, err of actions p/2…p) | err by index 0, p/4, p/2, 3p/4, p−1 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for t in tasks:
        for s in strategies:
            c = cells.get(f"{t}|{s}")
            if not c:
                continue
            full = [pr for e in c["episodes_data"] for pr in e.get("probe", []) if len(pr["err"]) == p]
            if not full:
                continue
            errs = np.array([pr["err"] for pr in full])
            hs = np.array([pr["h"] for pr in full])
            def gap(hs):
                before = np.concatenate([e[:h] for e, h in zip(errs, hs)])
                after = np.concatenate([e[h:] for e, h in zip(errs, hs)])
                return before, after

            before, after = gap(hs)
            sb, sa = gap(np.random.default_rng(0).permutation(hs))
            shuffled = (sa.mean() - sb.mean()) if len(sa) else float("nan")
            late = errs[:, p // 2:].mean(axis=1)
            idx = [0, p // 4, p // 2, 3 * p // 4, p - 1]
            by_index = " / ".join(f"{errs[:, i].mean():.3f}" for i in idx)
            lines.append(f"| {t} | `{s}` | {len(full)} | {hs.mean():.2f} | {before.mean():.3f} | "
                         f"{after.mean() if len(after) else float('nan'):.3f} | {shuffled:+.3f} | "
                         f"{spearman(hs, late):+.2f} | {by_index} |")
    return lines


def _plots(out, tasks, statics, cells, dists, p):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for i, t in enumerate(tasks):
        pts = [(e, cells[f"{t}|{s}"]["summary"]) for e, s in statics if f"{t}|{s}" in cells and "summary" in cells[f"{t}|{s}"]]
        if not pts:
            continue
        es = [e for e, _ in pts]
        r = np.array([100 * sm["success_rate"] for _, sm in pts])
        se = np.array([100 * sm["success_se"] for _, sm in pts])
        line = ax.errorbar(es, r, yerr=se, marker="o", capsize=3, label=f"{t} static")
        a = cells.get(f"{t}|autohorizon")
        if a and "summary" in a:
            ax.scatter([a["summary"]["horizon_mean"]], [100 * a["summary"]["success_rate"]], marker="*", s=160,
                       color=line[0].get_color(), edgecolor="k", zorder=5, label=f"{t} AutoHorizon (at mean e)")
        # AutoHorizon and the baselines as horizontal lines, as in the paper's Fig. 1
        adaptive = [k.split("|", 1)[1] for k in cells if k.startswith(f"{t}|") and _static_e(k.split("|", 1)[1]) is None]
        for j, s in enumerate(sorted(adaptive)):
            if "summary" in cells[f"{t}|{s}"]:
                ax.axhline(100 * cells[f"{t}|{s}"]["summary"]["success_rate"], color=f"C{(j + 1) % 10}",
                           linestyle="--" if s == "autohorizon" else ":", linewidth=1.2, label=f"{t} {s}")
    ax.set_xscale("log", base=2)
    ax.set_xticks([e for e, _ in statics])
    ax.set_xticklabels([str(e) for e, _ in statics])
    ax.set_xlabel("execution horizon e (static)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-5, 105)
    ax.set_title(f"Static execution horizon, p = {p}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "static_curve.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(max(4, 1.3 * len(dists) + 2), 4))
    if dists:
        labels = [f"{t}\n{s}" for t, s in dists]
        ax.boxplot(list(dists.values()), showmeans=True)
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=7)
    ax.set_ylabel("execution horizon per chunk")
    ax.set_ylim(0, p + 1)
    ax.set_title("Horizon distributions (adaptive strategies)")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(out / "horizons.png", dpi=110)
    plt.close(fig)


def combine(dirs: list[Path]) -> str:
    """One success table over several runs (the paper's Tab. 1 layout: strategies as rows, one
    column per task and checkpoint), for runs made with one checkpoint per task."""
    runs = [json.loads((d / "results.json").read_text()) for d in dirs]
    columns = [(r, t) for r in runs for t in r["meta"]["tasks"]]
    strategies = []
    for r in runs:
        strategies += [s for s in r["meta"]["strategies"] if s not in strategies]
    def label(r, t):
        latency = r["meta"].get("latency_ticks", 0)
        return f"{t} (`{Path(r['meta']['model']).name}`" + (f", latency {latency}" if latency else "") + ")"

    head = [label(r, t) for r, t in columns]
    lines = ["| strategy | " + " | ".join(head) + " |", "|---|" + "---|" * len(columns)]
    for s in strategies:
        row = []
        for r, t in columns:
            c = r["cells"].get(f"{t}|{s}")
            row.append(_pct(c["summary"]) if c and "summary" in c else "–")
        lines.append(f"| `{s}` | " + " | ".join(row) + " |")
    text = "\n".join(lines)
    print(text)
    return text


if __name__ == "__main__":
    if sys.argv[1] == "--async-table":
        async_table([Path(d) for d in sys.argv[2:]])
    elif sys.argv[1] == "--combine":
        combine([Path(d) for d in sys.argv[2:]])
    else:
        write_report(Path(sys.argv[1]))
