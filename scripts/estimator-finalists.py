#!/usr/bin/env python3
"""A CB-WCE's costliest episodes as `host attack --mixture` arguments: the estimator's finalists,
picked the way a search picks its own (docs/results.md, "The estimator's costliest episodes as
finalists"). Standard library only, so it runs wherever the phase folder is.

    scripts/estimator-finalists.py [--count N] [--waiting] [--label NAME] PHASE_DIR

For the N (default 3) episodes of a Phase II or III folder that cost most during the search (by
curve.csv's mean queue, or with --waiting by the waiting time summed over windows.csv), prints one
`--mixture NAME-eE=W1|W2|…` per line: the weights the episode's windows actually ran (windows.csv's
sampled w_ columns), one mixture per window, so the final stage replays the episode's demand
schedule on its held-out seeds. An attack whose horizon has another number of windows refuses them.

    host attack --plugin ppo --checkpoint P1 --no-search --horizon 6600 --rollouts 2 \
        $(scripts/estimator-finalists.py P2) --seed 42 --out final
"""
import csv
import json
import math
import os
import sys


def fail(msg):
    sys.exit(f"estimator-finalists: {msg}")


def main(argv):
    count, waiting, label, rest = 3, False, None, []
    it = iter(argv)
    for a in it:
        if a == "--count":
            try:
                count = int(next(it))
            except (StopIteration, ValueError):
                fail("--count needs a whole number")
            if count < 1:
                fail("--count must be at least 1")
        elif a == "--waiting":
            waiting = True
        elif a == "--label":
            label = next(it, None) or fail("--label needs a name")
        elif a.startswith("-"):
            fail(f"unknown option {a} (see the top of this script)")
        else:
            rest.append(a)
    if len(rest) != 1:
        fail("give one phase folder (a Phase II or III run with windows.csv)")
    d = rest[0]
    label = label or os.path.basename(os.path.normpath(d))
    try:
        with open(os.path.join(d, "phase.json")) as f:
            phase = json.load(f).get("phase")
        with open(os.path.join(d, "windows.csv"), newline="") as f:
            rows = list(csv.DictReader(f))
        with open(os.path.join(d, "curve.csv"), newline="") as f:
            curve = list(csv.DictReader(f))
    except OSError as e:
        fail(f"{d}: {e.strerror}: {e.filename} (give a Phase II or III folder)")
    except ValueError:
        fail(f"{d}/phase.json is not a phase record")
    if phase not in ("estimator", "robust"):
        fail(f"{d} is a {phase} phase, without a CB-WCE: give a Phase II or III folder")
    if not rows:
        fail(f"{d}/windows.csv has no windows: the phase ran no estimator episodes")
    groups = [k for k in rows[0] if k.startswith("w_")]
    if not groups:
        fail(f"{d}/windows.csv has no w_ columns")
    # Parsed once: (episode, window, waiting, weights) per window, and the curve's queue.
    try:
        windows = [
            (int(r["episode"]), int(r["window"]), float(r["waiting_vehicle_s"]), [float(r[g]) for g in groups])
            for r in rows
        ]
        queue = {int(r["episode"]): float(r["mean_queue"]) for r in curve}
    except (KeyError, TypeError, ValueError) as e:
        fail(f"{d}: windows.csv or curve.csv is not a phase's (a missing column or a bad number: {e})")
    if waiting:
        cost = {}
        for e, _, wait, _ in windows:
            cost[e] = cost.get(e, 0.0) + wait
    else:
        cost = queue
    # Episodes with windows and a finite cost, costliest first (the first of equals).
    episodes = {e for e, _, _, _ in windows}
    ranked = sorted((e for e in cost if e in episodes and math.isfinite(cost[e])), key=lambda e: (-cost[e], e))
    for e in ranked[:count]:
        mine = sorted((w, weights) for ep, w, _, weights in windows if ep == e)
        text = "|".join(",".join(f"{x:.6f}" for x in weights) for _, weights in mine)
        print(f"--mixture {label}-e{e}={text}")
        print(f"{label}: episode {e} cost {cost[e]:.1f} during the search", file=sys.stderr)

if __name__ == "__main__":
    main(sys.argv[1:])
