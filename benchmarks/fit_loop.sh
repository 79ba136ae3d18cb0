#!/usr/bin/env bash
# The measured loop of benchmarks/results/fit/README.md: fit an intuition's CPTs from a
# solved vanilla run, roll the fitted and written files out, then train with the fitted
# file against vanilla on seeds 0-4, one run at a time. Runs go to $RUNS (not committed);
# each run's result.json is copied to benchmarks/results/fit/runs/.
set -euo pipefail
R=benchmarks/results/fit
RUNS=${RUNS:-/tmp/fitruns}
SEEDS=${SEEDS:-"0 1 2 3 4"}
mkdir -p "$R/runs" "$RUNS"

train() {  # name env intuition-or-empty seed max-steps
  local name=$1 env=$2 intuit=$3 seed=$4 steps=$5
  [ -f "$R/runs/$name.json" ] && return 0
  rm -rf "${RUNS:?}/$name"
  shire train --env "$env" ${intuit:+--intuition "$intuit"} --stop-on-solve --seed "$seed" \
    --steps "$steps" --out "$RUNS/$name" -q > "$RUNS/$name.log" 2>&1
  cp "$RUNS/$name/result.json" "$R/runs/$name.json"
}

loop() {  # tag env written.intuit max-steps
  local tag=$1 env=$2 written=$3 steps=$4
  train "$tag-vanilla-s0" "$env" "" 0 "$steps"
  shire fit "$written" --run "$RUNS/$tag-vanilla-s0" --episodes 20 --seed 1000 --diff \
    -o "$R/${tag}_fitted.intuit" 2> "$R/${tag}_diff.txt"
  shire rollout "$written" "$R/${tag}_fitted.intuit" --episodes 100 --seed 5000 --json \
    > "$R/${tag}_rollout.jsonl"
  for s in $SEEDS; do
    train "$tag-vanilla-s$s" "$env" "" "$s" "$steps"
    train "$tag-fitted-s$s" "$env" "$R/${tag}_fitted.intuit" "$s" "$steps"
    [ "$tag" = cartpole ] && train "$tag-written-s$s" "$env" "$written" "$s" "$steps"
  done
}

loop cartpole CartPole-v1 intuitions/cartpole.intuit 200000
loop acrobot Acrobot-v1 "$R/acrobot.intuit" 300000
