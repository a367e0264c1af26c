#!/usr/bin/env python3
"""Tables of scripts/adversary.sh's run folder, in Markdown (docs/results.md, "The CB-WCE as an
adversary"): the search (every adversary's episodes against the frozen Phase I controller) and
the final stage on held-out seeds (the worst mixture each adversary found, the estimators' mean
mixtures, the uniform mixture and the 12 groups).

    scripts/adversary-summary.py [RUN_DIR]
"""
import csv
import json
import os
import re
import sys

run = sys.argv[1] if len(sys.argv) > 1 else os.path.expanduser("~/.cache/drmarl/runs/adversary-ppo-grid")


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def top_weights(weights, names, k=3):
    pairs = sorted(zip(weights, names), reverse=True)[:k]
    return ", ".join(f"{n} {w:.2f}" for w, n in pairs)


SEARCHES = [("cem", "attack-cem"), ("random", "attack-random"), ("cem by waiting", "attack-cem-waiting"),
            ("random by waiting", "attack-random-waiting")]
done = [d for _, d in SEARCHES if os.path.exists(os.path.join(run, d, "attack.json"))]
if not done:
    sys.exit(f"no finished attack under {run} (attack-*/attack.json)")
attack = json.load(open(os.path.join(run, done[0], "attack.json")))
training = attack["groups"]  # the simplex's vertices, in the order of every weight vector
# scripts/adversary.sh runs 6600 s grid episodes: 11 windows of 600 s, and curve.csv's
# estimator_reward is the mean per window in vehicle-seconds.
WINDOWS_PER_EPISODE = 11

print("| adversary | episodes | mean queue of its episodes | last quarter | worst episode | mean waiting veh·h per episode | most waiting in an episode |")
print("|---|---:|---:|---:|---:|---:|---:|")
variants = sorted(d[len("phase2-"):] for d in os.listdir(run) if d.startswith("phase2-") and os.path.isdir(os.path.join(run, d)))


def rewarded_by_waiting(variant):
    """Whether the variant's estimator is rewarded by the waiting time (the default): the
    settings its phase.json recorded, else configs/NAME.toml (a variant NAME-envsN has NAME's,
    scripts/adversary.sh)."""
    try:
        text = json.load(open(os.path.join(run, f"phase2-{variant}", "phase.json")))["estimator_config"]
    except (OSError, KeyError, ValueError):
        settings = re.sub(r"-envs[0-9]+$", "", variant)
        try:
            text = open(os.path.join(run, "configs", f"{settings}.toml")).read()
        except OSError:
            return True
    return not re.search(r'^\s*reward\s*=\s*"queue"', text, re.M)


for v in variants:
    path = os.path.join(run, f"phase2-{v}", "curve.csv")
    curve = rows(path) if os.path.exists(path) else []  # none yet: its first round is running
    if not curve:
        continue
    q = [float(r["mean_queue"]) for r in curve]
    last = q[-max(1, len(q) // 4):]
    if rewarded_by_waiting(v):
        wait = [float(r["estimator_reward"]) * WINDOWS_PER_EPISODE / 3600 for r in curve]
        waits = f"{sum(wait)/len(wait):.1f} | {max(wait):.1f}"
    else:
        waits = "— | —"  # its reward is the queue signal, not the waiting time
    print(f"| CB-WCE `{v}` | {len(q)} | {sum(q)/len(q):.1f} | {sum(last)/len(last):.1f} | {max(q):.1f} | {waits} |")
for label, d in SEARCHES:
    path = os.path.join(run, d, "search.csv")
    if not os.path.exists(path):
        continue
    s = rows(path)
    q = [float(r["queue"]) for r in s]
    wait = [float(r["waiting_vh"]) for r in s]
    last = q[-max(1, len(q) // 4):]
    print(f"| {label} search | {len(q)} | {sum(q)/len(q):.1f} | {sum(last)/len(last):.1f} | {max(q):.1f} | {sum(wait)/len(wait):.1f} | {max(wait):.1f} |")

print()
print("Final stage, held-out seeds (the same for every row):")
print()
print("| demand | queue | speed | waiting veh·h | largest weights |")
print("|---|---:|---:|---:|---|")
seen = set()
for label, d in SEARCHES:
    path = os.path.join(run, d, "final.csv")
    if not os.path.exists(path):
        continue
    for r in rows(path):
        name = r["demand"] if r["kind"] != "found" else f"{label}: {r['demand']}"
        if r["kind"] != "found" and name in seen:
            continue
        seen.add(name)
        w = [float(x) for x in r["weights"].split()] if r["weights"].strip() else []
        largest = top_weights(w, training) if r["kind"] in ("found", "estimator") and len(w) == len(training) else ""
        print(f"| {name} | {float(r['queue']):.1f} | {float(r['speed']):.2f} | {float(r['waiting_vh']):.1f} | {largest} |")
