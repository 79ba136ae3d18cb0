#!/usr/bin/env bash
# The measured loop of benchmarks/results/fit/README.md: fit an intuition's CPTs from a
# solved vanilla run (the source), roll the written and fitted files out, then train with
# the fitted file against vanilla on seeds 0-4, one run at a time. Runs go to $RUNS (not
# committed); each run's result.json is copied to benchmarks/results/fit/runs/.
#
#   CartPole: the grid's setting (the preset's 50k budget, solve_window=10, as shire bench
#   runs it). Acrobot has no preset: the built-in (SB3) defaults, a 500k budget.
set -euo pipefail
R=benchmarks/results/fit
RUNS=${RUNS:-/tmp/fitruns}
mkdir -p "$R/runs" "$RUNS"

train() {  # name env intuition-or-empty seed extra-flags...
  local name=$1 env=$2 intuit=$3 seed=$4
  shift 4
  [ -f "$R/runs/$name.json" ] && return 0
  if [ ! -f "$RUNS/$name/result.json" ]; then
    rm -rf "${RUNS:?}/$name"
    shire train --env "$env" ${intuit:+--intuition "$intuit"} --stop-on-solve --seed "$seed" \
      "$@" --out "$RUNS/$name" -q > "$RUNS/$name.log" 2>&1
  fi
  cp "$RUNS/$name/result.json" "$R/runs/$name.json"
}

fit() {  # tag written.intuit source-run: the fit, its diff, the rollouts
  local tag=$1 written=$2 source=$3
  [ -f "$R/${tag}_rollout.jsonl" ] && return 0
  shire fit "$written" --run "$source" --episodes 20 --seed 1000 --diff \
    -o "$R/${tag}_fitted.intuit" 2> "$R/${tag}_diff.txt"
  shire rollout "$written" "$R/${tag}_fitted.intuit" --episodes 100 --seed 5000 --json \
    > "$R/${tag}_rollout.jsonl"
}

seeds() {  # tag env "flags" seeds...: vanilla and the fitted file, seed by seed
  local tag=$1 env=$2 flags=$3
  shift 3
  for s in "$@"; do
    # shellcheck disable=SC2086  # the flags are words
    train "$tag-vanilla-s$s" "$env" "" "$s" $flags
    # shellcheck disable=SC2086
    train "$tag-fitted-s$s" "$env" "$R/${tag}_fitted.intuit" "$s" $flags
  done
}

# The sources: shire train --env CartPole-v1 --stop-on-solve --seed 0 (trained when the
# CartPole preset's budget was 100k; its config is runs/cartpole-source.config.toml), and
# Acrobot's vanilla seed-0 run, which is also seed 0 of its comparison.
train cartpole-source CartPole-v1 "" 0 --steps 100000
train acrobot-vanilla-s0 Acrobot-v1 "" 0 --steps 500000
fit cartpole intuitions/cartpole.intuit "$RUNS/cartpole-source"
fit cartpole_angvel intuitions/cartpole_angvel.intuit "$RUNS/cartpole-source"
fit acrobot "$R/acrobot.intuit" "$RUNS/acrobot-vanilla-s0"
seeds cartpole CartPole-v1 "--set solve_window=10" ${CARTPOLE_SEEDS:-0 1 2 3 4}
seeds acrobot Acrobot-v1 "--steps 500000" ${ACROBOT_SEEDS:-0 1 2 3 4}
