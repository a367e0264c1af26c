#!/usr/bin/env bash
# The parallel-runtime benchmarks of docs/benchmarks.md, in one command:
#   1. evaluation throughput: a 12-group eval (1 rollout x 3600 s, fixed-time) with --workers 1
#      and 2, alternating, and whether the report bytes are identical;
#   2. the host against bare sumo per group (host bench), with and without SUMO's tripinfo device;
#   3. Phase I training: episodes per hour for --envs 1, 2, 4 for each learner (4 episodes each);
#   4. worker memory over 108 evaluation episodes (12 groups x 9 rollouts x 600 s).
#   5. the learners' own compute (no SUMO): the plugins' speed examples for --envs 1, 2, 4.
#   6. the DR pipeline with the ablation, --workers 1 (one phase after another) against 2 (the
#      ablation beside Phases II-III), alternating, on a 3x3 netgenerate grid at the smoke budget;
#      and whether every phase's final checkpoint and the report's groups are identical.
# Usage: scripts/bench-parallel.sh [OUT_DIR] [SECTION ...]   (default ~/.cache/drmarl/bench-parallel;
#        sections eval, bench, train, memory, compute, pipeline; default all; LEARNERS="ppo ia2c" limits train,
#        COMPUTE_REPS=1 shortens compute)
# Prints tab-separated results; everything it ran stays in OUT_DIR.
set -euo pipefail
# OUT_DIR and DRMARL_HOST relative to where the command was typed, before changing folder.
OUT="$(realpath -m "${1:-$HOME/.cache/drmarl/bench-parallel}")"
H_GIVEN="${DRMARL_HOST:+$(realpath -m "$DRMARL_HOST")}"
cd "$(dirname "$0")/.."
H="${H_GIVEN:-$PWD/target/release/host}"
shift || true
SECTIONS="${*:-eval bench train memory compute pipeline}"
want() { [[ " $SECTIONS " == *" $1 "* ]]; }
mkdir -p "$OUT"
secs() { local t0 t1; t0=$(date +%s.%N); "$@" >/dev/null 2>>"$OUT/stderr.log"; t1=$(date +%s.%N); echo "$t1 - $t0" | bc; }

if want eval; then
echo "## evaluation throughput (12 groups x 1 x 3600 s, fixed-time)"
for rep in 1 2 3; do
  for w in 1 2; do
    rm -rf "$OUT/eval-w$w"
    s=$(secs "$H" eval --plugin fixed-time --rollouts 1 --horizon 3600 --workers $w --out "$OUT/eval-w$w")
    echo -e "eval\tworkers=$w\trep=$rep\t$s"
  done
  for f in report.json groups.csv timeseries.csv; do
    cmp -s "$OUT/eval-w1/$f" "$OUT/eval-w2/$f" && echo -e "identical\t$f" || echo -e "DIFFERENT\t$f"
  done
done

fi

if want bench; then
echo "## host vs bare sumo per group (3600 s, fixed-time)"
for g in $(seq 1 12); do
  for trip in with without; do
    flag=""; [ $trip = without ] && flag="--without-tripinfo"
    "$H" bench --group $g --repeat 3 --memory-episodes 0 $flag --out "$OUT/bench-$g-$trip" >/dev/null 2>>"$OUT/stderr.log"
    python3 -c "import json,sys; b=json.load(open('$OUT/bench-$g-$trip/bench.json')); print('bench\tgroup=$g\ttripinfo=$trip\thost=%.3f\tsumo=%.3f\tratio=%.3f' % (b['host_median_s'], b['sumo_median_s'], b['ratio']))"
  done
done

fi

if want train; then
echo "## Phase I: 4 episodes of 6600 s per learner and --envs"
for p in ${LEARNERS:-ppo ia2c ma2c iql-lr}; do
  for n in 1 2 4; do
    rm -rf "$OUT/train-$p-$n"
    s=$(secs "$H" train --plugin $p --episodes 4 --envs $n --checkpoint-every 100 --out "$OUT/train-$p-$n")
    ctl=$(python3 -c "import csv; r=list(csv.DictReader(open('$OUT/train-$p-$n/curve.csv'))); print('%.2f' % sum(float(x['controller_s']) for x in r))")
    q=$(python3 -c "import csv; r=list(csv.DictReader(open('$OUT/train-$p-$n/curve.csv'))); print('%.1f' % (sum(float(x['mean_queue']) for x in r)/len(r)))")
    echo -e "train\t$p\tenvs=$n\twall=$s\tcontroller_s=$ctl\tmean_queue=$q\tepisodes_per_hour=$(echo "4 * 3600 / $s" | bc -l | cut -c1-6)"
  done
done

fi

if want memory; then
echo "## worker memory over 108 episodes (max-pressure, 2 workers)"
rm -rf "$OUT/mem"
"$H" eval --plugin max-pressure --rollouts 9 --horizon 600 --workers 2 --out "$OUT/mem" >/dev/null 2>>"$OUT/stderr.log"
python3 -c "
import json
rows=[json.loads(l) for l in open('$OUT/mem/events.jsonl')]
g=[r['data'] for r in rows if r['kind']=='group']
print('memory\tleader_mb\t' + ' '.join('%.0f' % x['rss_mb'] for x in g))
print('memory\tworker_mb\t' + ' '.join('%.0f' % x['worker_rss_mb'] for x in g))
"
fi

if want compute; then
echo "## learner compute alone (grid spec, no SUMO), ${COMPUTE_REPS:-3} repetitions alternating"
cargo build --release --quiet -p ppo -p ia2c -p ma2c --examples
for rep in $(seq 1 "${COMPUTE_REPS:-3}"); do
  for p in ppo ia2c ma2c; do
    for n in 1 2 4; do
      echo -e "compute\trep=$rep\t$(target/release/examples/${p}_speed $n)"
    done
  done
done
fi

if want pipeline; then
echo "## host run --ablation random-mixture, --workers 1 against 2 (3x3 grid, 1200 veh/h, smoke)"
# SUMO's tools come with the wheel: scripts/setup.sh puts them on PATH.
(cd "$OUT" && netgenerate --grid --grid.number 3 --grid.length 200 --grid.attach-length 150 -o g3.net.xml >/dev/null \
  && netconvert --tls.guess true --tls.guess.threshold 0 -s g3.net.xml -o g3tl.net.xml >/dev/null)
printf '[import.demand]\ntotal_veh_per_hour = 1200.0\n' > "$OUT/g3-env.toml"
for rep in 1 2 3; do
  for w in 1 2; do
    rm -rf "$OUT/pipeline-w$w"
    s=$(secs "$H" run --plugin ppo --network "$OUT/g3tl.net.xml" --env-config "$OUT/g3-env.toml" --budget smoke \
      --ablation random-mixture --workers $w --out "$OUT/pipeline-w$w")
    echo -e "pipeline\tworkers=$w\trep=$rep\t$s"
  done
  same=identical
  for f in "$OUT"/pipeline-w1/*/checkpoints/ep000002/*; do
    cmp -s "$f" "${f/pipeline-w1/pipeline-w2}" || same="DIFFERENT: $f"
  done
  python3 -c "
import json
a, b = (json.load(open('$OUT/pipeline-w%d/report.json' % w)) for w in (1, 2))
same = [x['groups'] == y['groups'] for x, y in zip(a['controllers'], b['controllers'])]
print('pipeline\treport groups\t' + ('identical' if all(same) else 'DIFFERENT'))"
  echo -e "pipeline\tcheckpoints\t$same"
done
fi
