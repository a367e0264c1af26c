#!/usr/bin/env bash
# The CB-WCE measured as an adversary (issue 13, docs/attack.md "The CB-WCE as an adversary"):
# one frozen Phase I controller; Phase II runs with several estimator settings, each a search of
# Phase II's episodes (40 at quick) against it; CEM and random search with the same episodes and horizon,
# maximising the queue and (separately) the waiting time, the estimator's reward;
# then one final stage on held-out seeds with every search's worst candidates, every
# estimator's mean mixture, the uniform mixture and the 12 groups.
#
#   scripts/adversary.sh [RUN_DIR]        (default ~/.cache/drmarl/runs/adversary-ppo-grid)
#
# Resumable: rerun the same command after an interruption; finished steps are kept.
# Environment: HOST (the host binary, default target/release/host), PLUGIN (ppo), SEED (42),
# BUDGET (quick), PHASE1 (an existing Phase I folder to attack instead of training one, e.g. the
# paper-budget run's phase1; linked as RUN_DIR/phase1), VARIANTS (the Phase II settings to run, names of the files written below; empty:
# no estimator, the searches only), OBJECTIVES (what the searches maximise: queue waiting),
# OPTIMISERS (the searches to run, in order: cem random), JOBS (Phase II variants trained at once, 1).
# A variant NAME-envsN runs NAME's settings with N environments per round (--envs N: the estimator
# draws a mixture per environment and window and learns from all of them, a batch bandit);
# NAME-envsN-seedS the same on master seed S (the estimator's streams and the rounds' seeds).
set -euo pipefail
# Every path is resolved before the script changes folder: RUN_DIR, HOST and PHASE1 relative to
# where it was typed, the default host relative to this checkout.
repo=$(cd "$(dirname "$0")/.." && pwd)
run=$(realpath -m "${1:-$HOME/.cache/drmarl/runs/adversary-ppo-grid}")
host=$(realpath -m "${HOST:-$repo/target/release/host}")
[ -x "$host" ] || { echo "no host binary at $host: build it (cargo build --release) or give HOST" >&2; exit 1; }
phase1_from=${PHASE1:+$(realpath "$PHASE1")}
plugin=${PLUGIN:-ppo}
seed=${SEED:-42}
budget=${BUDGET:-quick}
variants=${VARIANTS-paper adam8 adam8-kl10 adam8-kl40}
objectives=${OBJECTIVES:-queue waiting}
optimisers=${OPTIMISERS:-cem random}
mkdir -p "$run/configs"
cd "$run"
log() { printf '%s  %s\n' "$(date -u +%H:%M:%S)" "$*" | tee -a steps.log; }

# train DIR ARGS...: a phase, resumed when its folder exists.
train() {
    local dir=$1; shift
    if [ -e "$dir/phase.json" ]; then
        log "resume $dir"
        "$host" train --resume "$dir" >>"$dir.log" 2>&1
    else
        log "start $dir"
        "$host" train "$@" --seed "${vseed:-$seed}" --out "$dir" >>"$dir.log" 2>&1
    fi
}

# Estimator settings: the paper's, and a faster optimiser with and without the pull to uniform.
printf 'optimizer = "adam"\nlr = 1e-3\n' > configs/cnn-adam.toml
: > configs/paper.toml
printf 'updates_per_episode = 8\n' > configs/adam8.toml
printf 'updates_per_episode = 8\nkl_to_uniform = 10.0\n' > configs/adam8-kl10.toml
printf 'updates_per_episode = 8\nkl_to_uniform = 40.0\n' > configs/adam8-kl40.toml
printf 'updates_per_episode = 8\nkl_to_uniform = 100.0\n' > configs/adam8-kl100.toml
# The fast estimator rewarded by the queue (the authors' signal), to set beside the searches
# that maximise the queue.
printf 'updates_per_episode = 8\nreward = "queue"\n' > configs/adam8-queue.toml
# Paired rounds (common random numbers across a round's environments, leave-one-out advantages;
# run them as NAME-envs4), with return-to-go credit (rtg), a trust region of KL 0.002 / 0.01 /
# 0.02 per update (trN), a buffer of one round (onpolicy) and a smaller initial σ (stdN: log σ
# −N/10): docs/results.md, "Paired rounds".
q='updates_per_episode = 8\nreward = "queue"\nadvantage = "paired"\n'
on='batch_size = 44\nbuffer_capacity = 44\n'
rtg='credit = "return-to-go"\n'
printf "$q" > configs/adam8-queue-paired.toml
printf "$q$rtg" > configs/adam8-queue-paired-rtg.toml
printf "${q}max_update_kl = 0.002\n" > configs/adam8-queue-paired-tr002.toml
printf "${q}max_update_kl = 0.02\n" > configs/adam8-queue-paired-tr02.toml
printf "${q}max_update_kl = 0.002\n$on" > configs/adam8-queue-paired-tr002-onpolicy.toml
printf "${q}max_update_kl = 0.01\n$on" > configs/adam8-queue-paired-tr01-onpolicy.toml
printf "$q${rtg}max_update_kl = 0.002\n$on" > configs/adam8-queue-paired-rtg-tr002-onpolicy.toml
printf "$q${rtg}max_update_kl = 0.01\n$on" > configs/adam8-queue-paired-rtg-tr01-onpolicy.toml
printf "$q${rtg}max_update_kl = 0.002\n${on}init_log_std = -1.0\n" > configs/adam8-queue-paired-rtg-tr002-onpolicy-std10.toml
printf "$q${rtg}max_update_kl = 0.002\n${on}init_log_std = -1.5\n" > configs/adam8-queue-paired-rtg-tr002-onpolicy-std15.toml
# One noise draw per environment and episode, mirrored within each pair of environments (ep-anti):
# a round compares whole-episode directions, with return-to-go credit or each window's own.
ea='noise = "episode"\nantithetic = true\n'
printf "$q${rtg}max_update_kl = 0.002\n${on}init_log_std = -1.0\n$ea" > configs/adam8-queue-paired-rtg-tr002-onpolicy-std10-ep-anti.toml
printf "${q}max_update_kl = 0.002\n${on}init_log_std = -1.0\n$ea" > configs/adam8-queue-paired-tr002-onpolicy-std10-ep-anti.toml
# The same with the pull to uniform (klB: kl_to_uniform = B), against the walk onto a cheap vertex
# that seed 2 took after passing costly mixtures.
for b in 1 3; do
    printf "${q}max_update_kl = 0.002\n${on}init_log_std = -1.0\n${ea}kl_to_uniform = $b.0\n" \
        > configs/adam8-queue-paired-tr002-onpolicy-std10-ep-anti-kl$b.toml
done

if [ -n "$phase1_from" ]; then
    [ -e phase1 ] || ln -s "$phase1_from" phase1
    [ -e phase1/phase.json ] || { echo "PHASE1=$PHASE1 is not a phase folder" >&2; exit 1; }
    log "attack the Phase I of $(realpath phase1)"
else
    train phase1 --plugin "$plugin" --budget "$budget"
fi
# variant V: Phase II with V's settings (NAME-envsN: NAME's, with N environments; a further
# -seedS: on master seed S instead of SEED, against the same controller).
variant() {
    local v=$1 settings=$1 envs=1 vseed=$seed
    if [[ $settings =~ ^(.+)-seed([0-9]+)$ ]]; then settings=${BASH_REMATCH[1]} vseed=${BASH_REMATCH[2]}; fi
    if [[ $settings =~ ^(.+)-envs([0-9]+)$ ]]; then settings=${BASH_REMATCH[1]} envs=${BASH_REMATCH[2]}; fi
    [ -e "configs/$settings.toml" ] || { echo "variant $v: no settings configs/$settings.toml" >&2; return 1; }
    local backbone=cnn
    [ "$settings" = paper ] || backbone="cnn@$run/configs/cnn-adam.toml"
    train "phase2-$v" --phase estimator --controller-from phase1 --estimator "$backbone" \
        --estimator-config "configs/$settings.toml" --budget "$budget" --envs "$envs"
}
estimators=()
running=()
for v in $variants; do
    variant "$v" &
    running+=($!)
    estimators+=(--estimator-from "phase2-$v")
    if [ "${#running[@]}" -ge "${JOBS:-1}" ]; then
        wait "${running[0]}" || { echo "a Phase II variant failed: see $run/phase2-*.log" >&2; exit 1; }
        running=("${running[@]:1}")
    fi
done
for p in ${running[@]+"${running[@]}"}; do
    wait "$p" || { echo "a Phase II variant failed: see $run/phase2-*.log" >&2; exit 1; }
done

# The black-box searches with Phase II's episodes and horizon (40 × 6600 s at quick: 5 × 8).
first=(${variants})
episodes=$(python3 -c "import json;print(json.load(open('phase2-${first[0]:-}/phase.json'))['episodes'])" 2>/dev/null || echo 40)
# By queue (the report's metric) and by waiting (the estimator's own reward).
for objective in $objectives; do
    for opt in $optimisers; do
        name="attack-$opt"
        [ "$objective" = queue ] || name="attack-$opt-$objective"
        if [ ! -e "$name/attack.json" ]; then
            log "attack $opt by $objective"
            "$host" attack --plugin "$plugin" --checkpoint phase1 --optimiser "$opt" --objective "$objective" \
                --population 8 --generations $((episodes / 8)) --horizon 6600 --rollouts 2 \
                ${estimators[@]+"${estimators[@]}"} --seed "$seed" --out "$name" >"$name.log" 2>&1
        fi
    done
done
log "done: $run/attack-*/attack.md, phase2-*/curve.csv; tables: scripts/adversary-summary.py $run"
