#!/usr/bin/env bash
# Measure again what the docs publish: each part runs its measuring command, which writes a results
# file (the figures, the command, commit, date and machine) under results/, then the docs' tables
# are regenerated from those files (python scripts/tables.py). Run it alone on the machine: the
# speed figures are wall-clock.
#
# Usage: bash scripts/results.sh PART...      parts, in the order "all" runs them (time on 2 cores):
#   env       spreadlab bench env                          -> results/env_throughput.json   (minutes)
#   parity    benchmarks/parity_drift.py                   -> results/parity_drift.json     (minutes)
#   train     benchmarks/train_throughput.py (fast preset) -> results/train_throughput.json (minutes)
#   wide      the same, preset=wide, time to success only  -> results/train_wide.json       (minutes)
#   algos     benchmarks/algos.py                          -> results/algos.json            (minutes)
#   scaling   benchmarks/scaling.py env, training, workers -> results/scaling_env.json      (minutes)
#   tune      spreadlab tune, every learner (IPPO on two   -> results/tune_ALGO.json        (hours)
#             selection seeds, docs/algorithms.md says why)
#   compare   spreadlab compare, 5 seeds                   -> results/compare.json          (hours)
#   long      the same at 10M env steps, 3 seeds, the      -> results/compare_10m_*.json    (hours)
#             off-policy learners and IPPO (do they stop climbing?), in two groups of about
#             90 minutes each; a group whose results file is in results/ is not run again
#   reproduce spreadlab reproduce                          -> results/reproduce.json        (hours)
#   benchmarl benchmarks/benchmarl_side_by_side.py         -> results/benchmarl.json        (an hour)
#             (builds .venv-benchmarl first: benchmarks/benchmarl/setup.sh)
#   offpolicy the same, BenchMARL's and spreadlab's QMIX,  -> results/benchmarl_offpolicy.json
#             VDN, IQL, MADDPG at 500k env steps, 3 seeds, 2 at a time (hours: BenchMARL's
#             defaults take 1,000 gradient steps per 6,000 env steps)
#   jaxmarl   benchmarks/jaxmarl_side_by_side.py           -> results/jaxmarl.json          (minutes)
#             (builds .venv-jaxmarl first; needs JAXMARL_SRC=a JaxMARL checkout)
#   profile   benchmarks/profile_iteration.py              -> results/profile_iteration.json (minutes)
#   learning  benchmarks/learning_ab.py: the code of the     -> results/learning_simplify.json (an hour)
#             speed work at its height (commit 5485b83) and     results/learning_simplify_wide.json
#             now, learning (4 seeds of wide) and speed         results/speed_simplify.json
# The many-agent targets (results/scaling_targets.json, results/scaling_networks.json,
# results/matched_in_view.json) are measured as docs/scaling.md says. tune, compare, long, reproduce,
# benchmarl and offpolicy keep their runs (or rows) under runs/ and resume after a stop: rerun the
# same part to go on. A search whose chosen point is not the learner's defaults fails the test that the
# defaults are the published choice (tests/test_tune.py) until the defaults are set to it.
set -euo pipefail
cd "$(dirname "$0")/.."
[ "$#" -gt 0 ] || { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; exit 2; }
if [ "$1" = all ]; then set -- env parity train wide algos scaling profile learning tune compare long reproduce benchmarl offpolicy jaxmarl; fi
PY=.venv/bin/python
SL=.venv/bin/spreadlab
[ -x "$SL" ] || { echo "results.sh: no .venv here: run bash scripts/test.sh (or scripts/run.sh) first" >&2; exit 2; }
for part in "$@"; do  # every part known before anything runs
  case "$part" in
    env|parity|train|wide|algos|scaling|profile|learning|tune|compare|long|reproduce|benchmarl|offpolicy|jaxmarl) ;;
    *) echo "results.sh: unknown part '$part' (see: bash scripts/results.sh)" >&2; exit 2 ;;
  esac
done
mkdir -p results
for part in "$@"; do
  echo "[$(date +%H:%M:%S)] $part" >&2
  case "$part" in
    env)
      "$PY" -m pip install --quiet --disable-pip-version-check -e '.[bench]'  # VMAS, the peer
      "$SL" bench env --out results/env_throughput.json ;;
    parity) "$PY" benchmarks/parity_drift.py --seeds 20 --out results/parity_drift.json ;;
    train) "$PY" benchmarks/train_throughput.py --seconds 15 --eval-every 8 --out results/train_throughput.json ;;
    wide) "$PY" benchmarks/train_throughput.py --skip-throughput --preset wide --out results/train_wide.json ;;
    algos) "$PY" benchmarks/algos.py --seconds 15 --budget 2000000 --out results/algos.json ;;
    scaling)
      rm -rf runs/results/scaling
      "$PY" benchmarks/scaling.py --out runs/results/scaling --skip-nets
      cp runs/results/scaling/scaling.json results/scaling_env.json ;;
    tune)
      for algo in qmix vdn iql maddpg mappo ippo; do
        # A diverged point fails its run (exit 1) and scores nothing; tune.json is still written
        # (and a failure before that leaves none, so nothing old is published as new).
        rm -f "runs/tune/$algo/tune.json"
        # IPPO's choice on seed 100 alone failed on seeds 0 and 1 (docs/algorithms.md): its
        # search has a second selection seed.
        seeds=100; if [ "$algo" = ippo ]; then seeds=100,101; fi
        "$SL" tune "$algo" --seeds "$seeds" --jobs 2 --out "runs/tune/$algo" || [ "$?" -eq 1 ]
        cp "runs/tune/$algo/tune.json" "results/tune_$algo.json"
      done ;;
    compare)
      "$SL" compare --seeds 5 --budget 2000000 --jobs 2 --out runs/compare
      cp runs/compare/results.json results/compare.json ;;
    long)
      # Two groups, so that each fits a working session on 2 cores; remove a group's results
      # file to measure it again.
      for group in qmix,vdn iql,maddpg,ippo; do
        name="compare_10m_${group//,/_}"
        [ -f "results/$name.json" ] && { echo "results.sh: long: results/$name.json is there; skipped" >&2; continue; }
        "$SL" compare --algos "$group" --seeds 3 --budget 10000000 --jobs 2 --out "runs/$name"
        cp "runs/$name/results.json" "results/$name.json"
      done ;;
    reproduce)
      "$SL" reproduce --jobs 2 --long-paper-seeds 2 --out runs/reproduce
      cp runs/reproduce/results.json results/reproduce.json ;;
    jaxmarl)
      [ -n "${JAXMARL_SRC:-}" ] || { echo "results.sh: jaxmarl: set JAXMARL_SRC to a JaxMARL checkout (git clone https://github.com/FLAIROx/JaxMARL)" >&2; exit 2; }
      bash benchmarks/jaxmarl/setup.sh
      "$PY" benchmarks/jaxmarl_side_by_side.py --jaxmarl-src "$JAXMARL_SRC" --rounds 3 --seconds 20 --out results/jaxmarl.json ;;
    profile) "$PY" benchmarks/profile_iteration.py --out results/profile_iteration.json ;;
    learning)
      "$PY" benchmarks/learning_ab.py --before 5485b83 --budgets 3000000 30000000 --out results/learning_simplify.json
      "$PY" benchmarks/learning_ab.py --before 5485b83 --presets wide --seeds 2 3 --budgets 30000000 --out results/learning_simplify_wide.json
      "$PY" benchmarks/learning_ab.py --before 5485b83 --speed 20 --rounds 3 --budgets 1000000000 1000000000 --out results/speed_simplify.json ;;
    benchmarl)
      bash benchmarks/benchmarl/setup.sh
      .venv-benchmarl/bin/python benchmarks/benchmarl_side_by_side.py --seeds 0 1 2 --out runs/results/benchmarl.json
      cp runs/results/benchmarl.json results/benchmarl.json ;;
    offpolicy)
      bash benchmarks/benchmarl/setup.sh
      runs=""; for algo in qmix vdn iql maddpg; do runs="$runs benchmarl-$algo-spreadlab"; done
      for algo in qmix vdn iql maddpg; do runs="$runs spreadlab-$algo"; done
      # Hours may outlast a session: a fresh checkout goes on from the rows committed so far
      # (to measure every run again, remove benchmarl_offpolicy.json from results/ and runs/results/).
      [ -f runs/results/benchmarl_offpolicy.json ] || { mkdir -p runs/results; cp results/benchmarl_offpolicy.json runs/results/ 2>/dev/null || true; }
      # shellcheck disable=SC2086
      .venv-benchmarl/bin/python benchmarks/benchmarl_side_by_side.py --runs $runs --env-steps 500000 --seeds 0 1 2 --episodes 1000 --jobs 2 --out runs/results/benchmarl_offpolicy.json
      cp runs/results/benchmarl_offpolicy.json results/benchmarl_offpolicy.json ;;
  esac
done
"$PY" scripts/tables.py
