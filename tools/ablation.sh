#!/usr/bin/env bash
# Regenerate the ablation tables of docs/REALISTIC_FOG.md: simulates the realistic evaluation
# and calibration sets into out/ablation/ on first use (about 10 minutes on two cores), then
# calibrates and scores every estimator configuration (a few minutes). Extra arguments go to
# `politof ablation` (e.g. --out DIR, --size 160x120, --photons 300000, --no-timing).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$here/tools/env.sh"
cd "$here"
exec nice -n 19 python -m politof_node.cli ablation "$@"
