#!/usr/bin/env bash
# The measured loop of benchmarks/results/fit/README.md: fit an intuition's CPTs from a
# solved vanilla run, roll the fitted and written files out, then train with the fitted
# file against vanilla on seeds 0-4, one run at a time. Runs go to $RUNS (not committed);
# each run's result.json is copied to benchmarks/results/fit/runs/.
set -euo pipefail
R=benchmarks/results/fit
RUNS=${RUNS:-/tmp/fitruns}
mkdir -p "$R/runs" "$RUNS"

train() {  # name env intuition-or-empty seed steps-or-empty (empty: the preset's)
  local name=$1 env=$2 intuit=$3 seed=$4 steps=$5
  [ -f "$R/runs/$name.json" ] && return 0
  if [ ! -f "$RUNS/$name/result.json" ]; then
    rm -rf "${RUNS:?}/$name"
    shire train --env "$env" ${intuit:+--intuition "$intuit"} --stop-on-solve --seed "$seed" \
      ${steps:+--steps "$steps"} --out "$RUNS/$name" -q > "$RUNS/$name.log" 2>&1
  fi
  cp "$RUNS/$name/result.json" "$R/runs/$name.json"
}

fit() {  # tag env written.intuit max-steps: the vanilla run of seed 0, the fit, the rollouts
  local tag=$1 env=$2 written=$3 steps=$4
  train "$tag-vanilla-s0" "$env" "" 0 "$steps"
  [ -f "$R/${tag}_rollout.jsonl" ] && return 0
  shire fit "$written" --run "$RUNS/$tag-vanilla-s0" --episodes 20 --seed 1000 --diff \
    -o "$R/${tag}_fitted.intuit" 2> "$R/${tag}_diff.txt"
  shire rollout "$written" "$R/${tag}_fitted.intuit" --episodes 100 --seed 5000 --json \
    > "$R/${tag}_rollout.jsonl"
}

seeds() {  # tag env max-steps seeds...: vanilla and the fitted file, seed by seed
  local tag=$1 env=$2 steps=$3
  shift 3
  for s in "$@"; do
    train "$tag-vanilla-s$s" "$env" "" "$s" "$steps"
    train "$tag-fitted-s$s" "$env" "$R/${tag}_fitted.intuit" "$s" "$steps"
  done
}

# CartPole anneals its learning rate over total_steps: every run keeps the preset's 100k.
# Acrobot has no preset (the built-in defaults, no annealing): a 500k cap.
fit cartpole CartPole-v1 intuitions/cartpole.intuit ""
fit acrobot Acrobot-v1 "$R/acrobot.intuit" 500000
seeds cartpole CartPole-v1 "" ${CARTPOLE_SEEDS:-0 1 2 3 4}
seeds acrobot Acrobot-v1 500000 ${ACROBOT_SEEDS:-0 1 2 3 4}
