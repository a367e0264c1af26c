#!/usr/bin/env python3
"""The queue of every episode of some adversaries of scripts/adversary.sh's run folder, as one SVG
line chart (docs/results.md, "Paired rounds, a trust region and return-to-go"). Standard library
only, so it runs wherever the run folder is.

    scripts/adversary-curves.py [--mean-of N] OUT.svg RUN_DIR NAME[=LABEL] ...

--mean-of N plots the mean of each block of N episodes (a round of --envs N, or half a CEM
generation of 8) at the block's last episode, instead of every episode.

A NAME is a Phase II variant (the folder phase2-NAME: its curve.csv) or a search (attack-cem,
attack-random: its search.csv, in candidate order).
"""
import csv
import os
import sys
from xml.sax.saxutils import escape

COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf"]


def queues(run, name):
    if name.startswith("attack-"):
        path, column = os.path.join(run, name, "search.csv"), "queue"
    else:
        path, column = os.path.join(run, f"phase2-{name}", "curve.csv"), "mean_queue"
    with open(path, newline="") as f:
        return [float(r[column]) for r in csv.DictReader(f)]


def main():
    args = sys.argv[1:]
    block = 1
    if args[:1] == ["--mean-of"]:
        if len(args) < 2 or not args[1].isdigit() or int(args[1]) < 1:
            sys.exit("--mean-of needs a whole number of episodes, 1 or more")
        block, args = int(args[1]), args[2:]
    if len(args) < 3:
        sys.exit(__doc__)
    out, run, names = args[0], args[1], args[2:]
    series = []
    for arg in names:
        name, _, label = arg.partition("=")
        q = queues(run, name)
        # Points at episodes block, 2·block, … (index block−1, …): the mean of each full block.
        means = [sum(q[i:i + block]) / block for i in range(0, len(q) - block + 1, block)]
        series.append((label or name, [(i * block + block - 1, v) for i, v in enumerate(means)]))
    width, height, left, right, top, bottom = 820, 420, 60, 300, 20, 45
    n_max = max(p[-1][0] + 1 for _, p in series)
    y_max = max(v for _, p in series for _, v in p) * 1.05
    x = lambda i: left + (width - left - right) * i / max(1, n_max - 1)
    y = lambda v: top + (height - top - bottom) * (1 - v / y_max)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" font-size="12">',
             f'<rect width="{width}" height="{height}" fill="white"/>']
    step = 100 if y_max > 300 else 50
    for v in range(0, int(y_max) + 1, step):
        parts.append(f'<line x1="{left}" x2="{width - right}" y1="{y(v):.1f}" y2="{y(v):.1f}" stroke="#ddd"/>')
        parts.append(f'<text x="{left - 6}" y="{y(v) + 4:.1f}" text-anchor="end">{v}</text>')
    for e in range(0, n_max + 1, 10):
        if e >= 1:
            parts.append(f'<text x="{x(e - 1):.1f}" y="{height - bottom + 16}" text-anchor="middle">{e}</text>')
    parts.append(f'<text x="{(left + width - right) / 2}" y="{height - 8}" text-anchor="middle">episode</text>')
    what = "the episode" if block == 1 else f"each {block} episodes"
    parts.append(f'<text x="14" y="{(top + height - bottom) / 2}" text-anchor="middle" '
                 f'transform="rotate(-90 14 {(top + height - bottom) / 2})">mean queue of {what} (vehicles)</text>')
    for i, (name, q) in enumerate(series):
        c = COLOURS[i % len(COLOURS)]
        pts = " ".join(f"{x(j):.1f},{y(v):.1f}" for j, v in q)
        parts.append(f'<polyline fill="none" stroke="{c}" stroke-width="1.6" points="{pts}"/>')
        ly = top + 16 + 18 * i
        parts.append(f'<line x1="{width - right + 12}" x2="{width - right + 32}" y1="{ly - 4}" y2="{ly - 4}" stroke="{c}" stroke-width="2"/>')
        parts.append(f'<text x="{width - right + 38}" y="{ly}">{escape(name)}</text>')
    parts.append("</svg>")
    with open(out + ".tmp", "w") as f:
        f.write("\n".join(parts) + "\n")
    os.replace(out + ".tmp", out)


if __name__ == "__main__":
    main()
