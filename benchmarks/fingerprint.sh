#!/bin/bash
# The behaviour fingerprint of a refactor: a fixed headless pilot of the demo protocol (2 simulated
# participants, seed 7) and the SHA-256 of every tick batch with its trial's step, attempt,
# condition, success, outcome and duration. A change that keeps behaviour prints the same hash.
# Usage: benchmarks/fingerprint.sh   (from the repository root; needs sqlite3 and make setup)
set -euo pipefail
cd "$(dirname "$0")/.."
DB="$(mktemp -d)/fingerprint.db"
.venv/bin/teleop-study pilot study_protocols/demo.yaml --participants 2 --seed 7 --db "sqlite:///$DB" --json >/dev/null
sqlite3 "$DB" "select t.step_key, t.attempt, t.condition, t.success, t.outcome, t.duration_s, hex(b.data)
               from tick_batches b join trials t on t.id = b.trial_id
               order by t.participant_id, t.step_key, t.attempt, b.seq" | sha256sum | cut -d' ' -f1
rm -rf "$(dirname "$DB")"
