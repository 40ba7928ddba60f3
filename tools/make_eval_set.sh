#!/usr/bin/env bash
# Regenerate the fixed evaluation set and the baseline comparison tables (docs/BASELINES.md).
#
#   tools/make_eval_set.sh [DATA_DIR] [OUT_DIR]
#
# 6 scenes x 3 fog densities (thin, medium, thick), each a multi-frequency capture at
# 40, 50, 60, 70 and 80 MHz with parallel and cross frames, 320x240 (SIZE overrides, e.g.
# SIZE=640x480). Every method runs on the 80 MHz slice; muraji2019 uses all five frequencies.
# Writes DATA_DIR/*.npz and OUT_DIR/{summary.md,summary.csv,per_capture.csv,figures/}.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# the catkin setup files read unset variables: source them without -u
set +u
# shellcheck disable=SC1091
source "$here/tools/env.sh"
set -u
cd "$here"
data="${1:-data/eval}"
out="${2:-out/eval}"
size="${SIZE:-320x240}"
methods="${METHODS:-polarimetric,cross,parallel,conventional,pdi,treibitz_schechner,zhang2022,fujimura2020,muraji2019,dehaze}"
politof simulate-set --out "$data" --scenes 6 --fogs thin,medium,thick --size "$size" \
  --fmod 40e6,50e6,60e6,70e6,80e6 --seed 0
politof evaluate "$data" --out "$out" --methods "$methods"
# every method against the estimator on the pixels both give depth on
python -m politof_node.cli.report "$data" --out "$out/paired.md" --methods "$methods"
