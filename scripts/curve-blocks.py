#!/usr/bin/env python3
"""A phase's curve.csv by blocks of episodes, as the tables of docs/benchmarks.md show it.

    scripts/curve-blocks.py PHASE_DIR [--block 40] [--cores 2]

Per block: wall time (wall_s is summed over the sessions a resumed phase ran in), episodes an
hour, the plugin's seconds per episode (controller_s: the leader's time in the plugin, per
environment), the share of the wall time the leader spent in the plugin while its workers
waited, the most the cores can have been busy ((L + cores (W - L)) / (cores W): every core busy
whenever the leader is not), and the median (range) of the episodes' mean queue.
"""
import argparse
import csv
import statistics
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("phase_dir", type=Path)
    ap.add_argument("--block", type=int, default=40)
    ap.add_argument("--cores", type=int, default=2)
    a = ap.parse_args()
    path = a.phase_dir / "curve.csv"
    try:
        rows = list(csv.DictReader(path.open()))
    except OSError as e:
        print(f"error: {path}: {e.strerror}", file=sys.stderr)
        return 1
    need = {"episode", "wall_s", "controller_s", "mean_queue"}
    if not rows or not need <= rows[0].keys():
        print(f"error: {path}: not a phase's curve (needs columns {sorted(need)})", file=sys.stderr)
        return 1
    if a.block < 1 or a.cores < 1:
        print("error: --block and --cores must be at least 1", file=sys.stderr)
        return 1
    print("| episodes | wall | episodes / h | plugin s per episode | leader, workers waiting | cores busy at most | median queue (range) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    last_wall = 0.0
    for start in range(0, len(rows), a.block):
        block = rows[start : start + a.block]
        wall = float(block[-1]["wall_s"]) - last_wall
        last_wall = float(block[-1]["wall_s"])
        leader = sum(float(r["controller_s"]) for r in block)
        queues = [float(r["mean_queue"]) for r in block]
        busy = (leader + a.cores * max(wall - leader, 0.0)) / (a.cores * wall) if wall > 0 else float("nan")
        rate = len(block) / (wall / 3600) if wall > 0 else float("nan")
        print(
            f"| {block[0]['episode']}–{block[-1]['episode']} | {wall / 60:.1f} min | {rate:.0f} | "
            f"{leader / len(block):.1f} | {leader / wall:.0%} | {busy:.0%} | "
            f"{statistics.median(queues):.1f} ({min(queues):.1f}–{max(queues):.1f}) |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
