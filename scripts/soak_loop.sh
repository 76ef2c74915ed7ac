#!/usr/bin/env bash
# Soak of the 250 Hz EGM loop under CPU load: not a CI test.
#
#   scripts/soak_loop.sh [SECONDS] [extra egm-dmp bench-loop options...]
#
# Runs `egm-dmp bench-loop --load` with SECONDS per phase (default 600: ten minutes of
# the bare echo, then ten minutes of the daemon with recording on), so about 21 minutes
# in all. Extra options go to bench-loop, e.g. the real-time policy under test:
#
#   scripts/soak_loop.sh 600 --fifo 50            # the documented soak
#   scripts/soak_loop.sh 120 --fifo 50            # a short version
#
# Writes report.txt and report.json to $SOAK_OUT (default ./soak-<date>); with
# SOAK_KEEP=1 also the MCAP log and the raw latencies (run/). EGM_DMP selects the
# egm-dmp executable (default: egm-dmp on PATH). Exit status: that of bench-loop
# (0 every target met, 1 a target missed, 2 the run failed).
set -euo pipefail

seconds="${1:-600}"
if [[ $# -gt 0 ]]; then shift; fi
out="${SOAK_OUT:-soak-$(date +%Y%m%dT%H%M%S)}"
egm="${EGM_DMP:-egm-dmp}"
mkdir -p "$out"
keep=()
if [[ "${SOAK_KEEP:-0}" == "1" ]]; then keep=(--keep "$out/run"); fi

echo "soak: ${seconds} s per phase under load, output in $out" >&2
set +e
"$egm" bench-loop --seconds "$seconds" --load --json-out "$out/report.json" "${keep[@]}" "$@" \
    | tee "$out/report.txt"
status=${PIPESTATUS[0]}
set -e
echo "soak: exit status $status" >&2
exit "$status"
