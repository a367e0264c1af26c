#!/usr/bin/env python3
"""A finished `host run`'s per-group table beside the paper's columns, as docs/results.md shows it.

    scripts/paper-table.py RUN_DIR [--paper CSV]

RUN_DIR holds the report.json of `host run` for one learning plugin: its Phase I, DR and, where
it ran, random-mixture controllers. The paper's columns come from
../shared/reference/results/<network>_horizon_averages.csv (chosen from the report's network
unless --paper names a file): the plugin's Phase I row (`<family>_marl` on the grid,
`<family>_real` on Monaco) and its retrained row. Groups are matched by position (the paper's
group_index 0-11 is our group 1-12); the last group is where the two sides differ (the paper's
5x5_sparse or Real_Life_Monaco against our generated unseen group), so it is starred.

Cells are queue (vehicles) / speed (m/s). After the table: the groups on which DR's queue is
more than 10 % above Phase I's or the ablation's (issue 13's bar), and the count of groups on
which DR beats the ablation; then the estimator's top weights at the end of Phases II and III.
"""
import argparse
import csv
import json
import sys
from pathlib import Path

# The paper's CSV names a family by the authors' short names.
FAMILY = {"ia2c": "ia2c", "ma2c": "ma2c", "ppo": "ppo", "iql-lr": "iqll", "iqll": "iqll"}


def arm_of(label: str) -> str | None:
    """`ppo (Phase I)` -> `phase1`; the labels are host/src/phases' own."""
    for suffix, arm in (("(Phase I)", "phase1"), ("(DR)", "dr"), ("(random mixture)", "ablation")):
        if label.endswith(suffix):
            return arm
    return None


def paper_rows(path: Path, family: str):
    """{variant: [(queue, speed) by group position]} for one family."""
    out: dict[str, dict[int, tuple[float, float]]] = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            if row.get("family") != family:
                continue
            i = int(row["group_index"])
            out.setdefault(row["variant"], {})[i] = (
                float(row["queue_horizon_average"]),
                float(row["speed_horizon_average"]),
            )
    return {v: [g[i] for i in sorted(g)] for v, g in out.items()}


def cell(q: float, s: float) -> str:
    return f"{q:.1f} / {s:.2f}"


def pct(new: float, old: float) -> str:
    if old == 0:
        return "n/a"
    d = 100.0 * (new - old) / old
    return f"{d:+.1f} %".replace("-", "−")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--paper", type=Path, help="the paper's horizon averages (default: from the network)")
    a = ap.parse_args()
    report_path = a.run_dir / "report.json"
    try:
        report = json.loads(report_path.read_text())
    except OSError as e:
        print(f"error: {report_path}: {e.strerror} (has the run's evaluation finished?)", file=sys.stderr)
        return 1
    except json.JSONDecodeError as e:
        print(f"error: {report_path}: not JSON ({e})", file=sys.stderr)
        return 1

    arms = {}
    for c in report.get("controllers", []):
        arm = arm_of(c["label"])
        if arm:
            arms[arm] = c
    if "phase1" not in arms or "dr" not in arms:
        labels = ", ".join(c["label"] for c in report.get("controllers", []))
        print(f"error: {report_path}: no Phase I and DR controllers of one learning plugin (has: {labels})", file=sys.stderr)
        return 1
    plugin = arms["phase1"]["plugin"]["name"]
    family = FAMILY.get(plugin)

    network = report.get("network", "")
    paper_path = a.paper
    if paper_path is None:
        if network in ("grid5x5", "monaco"):
            paper_path = Path(__file__).resolve().parent.parent.parent / "shared/reference/results" / f"{network}_horizon_averages.csv"
    paper = {}
    if paper_path is not None and family is not None:
        if not paper_path.is_file():
            print(f"error: {paper_path}: no such file", file=sys.stderr)
            return 1
        rows = paper_rows(paper_path, family)
        phase1_variant = next((v for v in ("marl", "real") if v in rows), None)
        if phase1_variant and "retrained" in rows:
            paper = {"phase1": rows[phase1_variant], "dr": rows["retrained"]}

    groups = report["groups"]
    cols = [k for k in ("phase1", "dr", "ablation") if k in arms]
    per = {k: {g["index"]: g for g in arms[k]["groups"]} for k in cols}
    heads = {"phase1": "Phase I", "dr": "DR (Phase III)", "ablation": "random mixture"}
    head = ["group"] + [heads[k] for k in cols] + ["DR Δqueue"]
    if paper:
        head += ["paper Phase I", "paper DR"]
    print("| " + " | ".join(head) + " |")
    print("|---|" + "---:|" * (len(head) - 1))
    n = len(groups)
    for pos, g in enumerate(groups):
        i = g["index"]
        star = "*" if g.get("unseen") or pos == n - 1 else ""
        row = [f"{i} {g['name']}{star}"]
        row += [cell(per[k][i]["queue"], per[k][i]["speed"]) for k in cols]
        row.append(pct(per["dr"][i]["queue"], per["phase1"][i]["queue"]))
        if paper:
            for k in ("phase1", "dr"):
                row.append(cell(*paper[k][pos]) if pos < len(paper[k]) else "")
        print("| " + " | ".join(row) + " |")

    # Ours: the report's own average and worst (host/src/eval.rs `summarise`); the paper's:
    # the same over its 12 rows.
    names = [g["name"] for g in groups]
    sums = {k: (arms[k]["average"], arms[k]["worst"]) for k in cols}
    for k in ("phase1", "dr") if paper else ():
        qs, ss = [q for q, _ in paper[k][:n]], [v for _, v in paper[k][:n]]
        wq, ws = qs.index(max(qs)), ss.index(min(ss))
        sums["paper " + k] = (
            {"queue": sum(qs) / len(qs), "speed": sum(ss) / len(ss)},
            {"queue": qs[wq], "queue_group": names[wq], "speed": ss[ws], "speed_group": names[ws]},
        )
    paper_cols = ["paper phase1", "paper dr"] if paper else []

    def summary(name, text, value, fmt_d):
        row = [f"**{name}**"] + [text(*sums[k]) for k in cols]
        row.append(fmt_d(value(*sums["dr"]), value(*sums["phase1"])))
        row += [text(*sums[k]) for k in paper_cols]
        print("| " + " | ".join(row) + " |")

    summary("average", lambda a, w: f"**{a['queue']:.1f} / {a['speed']:.2f}**", lambda a, w: a["queue"],
            lambda new, old: f"**{pct(new, old)}**")
    summary("worst queue", lambda a, w: f"{w['queue']:.1f} ({w['queue_group']})", lambda a, w: w["queue"],
            lambda new, old: f"**{pct(new, old)}**")
    summary("worst speed", lambda a, w: f"{w['speed']:.2f} ({w['speed_group']})", lambda a, w: w["speed"], pct)

    print()
    print("Cells: queue (vehicles) / speed (m/s); * the unseen group, where the paper's demand differs from ours.")
    if paper:
        print(f"Paper columns: `{family}` of {paper_path.name}.")
    for other in [k for k in ("phase1", "ablation") if k in cols]:
        worse = [
            f"{g['name']} ({pct(per['dr'][g['index']]['queue'], per[other][g['index']]['queue'])})"
            for g in groups
            if per["dr"][g["index"]]["queue"] > 1.10 * per[other][g["index"]]["queue"]
        ]
        print(f"DR's queue more than 10 % above {heads[other]}'s: {', '.join(worse) if worse else 'none'}.")
    if "ablation" in cols:
        wins = sum(per["dr"][g["index"]]["queue"] < per["ablation"][g["index"]]["queue"] for g in groups)
        print(f"DR's queue below the random mixture's on {wins} of {n} groups.")
    estimator = report.get("estimator") or {}
    for p in estimator.get("phases", []):
        w = p.get("mean_action", [])
        top = sorted(zip(w, estimator.get("groups", [])), reverse=True)[:3]
        print(
            f"The estimator's mean mixture over the last {p.get('last_episodes')} of Phase {p.get('phase')}'s "
            f"{p.get('episodes')} episodes: " + ", ".join(f"{g} {x:.3f}" for x, g in top)
            + (f" (uniform {1 / len(w):.3f})" if w else "") + "."
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
