#!/usr/bin/env bash
# Reproduce the measured figures of docs/reproduction.md and docs/performance.md, results in
# benchmarks/results/:
# - `vampc compare` on the two-link paper and UR5 scenarios;
# - `vampc bench` on every shipped scenario at its own horizon (bench-NAME.json) and at N = 20
#   (bench-NAME-N20.json), each file the median of three bench runs (`--runs 3`), with the
#   targets of issue 10 checked on the medians.
# Run it on an otherwise idle machine (the load average is recorded in each bench file).
# BENCH_DURATION_S shortens the reference runs (default: each scenario's 5 s).
set -euo pipefail
cd "$(dirname "$0")/.."
vampc=(python -m vampc.cli)  # this checkout's code
out=benchmarks/results
mkdir -p "$out"
duration=()
if [[ -n "${BENCH_DURATION_S:-}" ]]; then duration=(--duration "$BENCH_DURATION_S"); fi
for scenario in two_link_paper ur5_table; do
  "${vampc[@]}" compare "scenarios/$scenario.yaml" --out "runs/compare-$scenario" --quiet
  cp "runs/compare-$scenario/comparison.json" "$out/comparison-$scenario.json"
  cp "runs/compare-$scenario/comparison.md" "$out/comparison-$scenario.md"
done
for file in scenarios/*.yaml; do
  scenario=$(basename "$file" .yaml)
  "${vampc[@]}" bench "$file" --out "runs/bench-$scenario" --runs 3 --repeats 5 \
    ${duration[@]+"${duration[@]}"}
  cp "runs/bench-$scenario/bench.json" "$out/bench-$scenario.json"
  # N = 20 (N_c = 19): the step only (no IPOPT, no SQP iterated to tolerance).
  "${vampc[@]}" bench "$file" --out "runs/bench-$scenario-N20" --runs 3 --repeats 5 \
    --horizon-steps 20 --no-ipopt --no-sqp-converged ${duration[@]+"${duration[@]}"}
  cp "runs/bench-$scenario-N20/bench.json" "$out/bench-$scenario-N20.json"
done
