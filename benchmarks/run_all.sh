#!/usr/bin/env bash
# Run the live-teleoperation benchmarks and print their JSON (see README.md in this folder).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
echo "# load average: $(cut -d' ' -f1-3 /proc/loadavg)"
"$BIN/teleop-study" bench-stream --frames 1000
"$BIN/teleop-study" bench-latency --probes 200
"$BIN/teleop-study" bench-sessions --sessions 4 6 8 --seconds 20
"$BIN/teleop-study" bench-pilot --participants 1 4 8
"$BIN/teleop-study" bench-browser --viewport 1280x800 900x600 --viewer own-site same-origin
