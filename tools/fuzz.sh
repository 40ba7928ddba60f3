#!/usr/bin/env bash
# Fuzz both protocol parsers to RUNS executions each (default 1,000,000), starting from the
# committed seed corpora (fuzz/corpus/); new inputs go to a temporary directory, findings
# (crash-*, timeout-*, oom-*) to ARTIFACTS (default fuzz/artifacts/), with slow-unit-* files
# for inputs that took over 10 s (a busy machine, usually: replay them to see).  Exit
# non-zero on a finding.  Extra arguments go to both fuzzers (libFuzzer flags, e.g. -jobs=2).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
runs="${RUNS:-1000000}"
artifacts="${ARTIFACTS:-$here/fuzz/artifacts}"
# shellcheck disable=SC1091
source "$here/tools/env.sh"
mkdir -p "$artifacts"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
status=0
for target in apt usb_frames; do
  mkdir -p "$work/$target"
  extra=()
  [ "$target" = usb_frames ] && extra=(-max_len=4096)
  echo "[fuzz] fuzz_$target.py: $runs executions" >&2
  python "$here/fuzz/fuzz_$target.py" "$work/$target" "$here/fuzz/corpus/$target" \
    -runs="$runs" -artifact_prefix="$artifacts/${target}-" "${extra[@]}" "$@" \
    2> "$work/$target.log" || status=$?
  grep -E "INITED|DONE|ERROR|Done" "$work/$target.log" >&2 || true
done
exit "$status"
