#!/bin/bash
# The behaviour fingerprint of a refactor: a fixed headless pilot of the demo protocol (2 simulated
# participants, seed 7) and the SHA-256 of every tick batch's columns (names, dtypes and values,
# decoded: the hash does not depend on how a batch is compressed) with its trial's step, attempt,
# condition, success, outcome and duration. A change that keeps behaviour prints the same hash.
# Usage: benchmarks/fingerprint.sh   (from the repository root; needs make setup)
set -euo pipefail
cd "$(dirname "$0")/.."
DB="$(mktemp -d)/fingerprint.db"
.venv/bin/teleop-study pilot study_protocols/demo.yaml --participants 2 --seed 7 --db "sqlite:///$DB" --json >/dev/null
.venv/bin/python - "$DB" <<'PY'
import hashlib, sqlite3, sys
from server.storage.ticks import decode_batch
digest = hashlib.sha256()
rows = sqlite3.connect(sys.argv[1]).execute(
    "select t.step_key, t.attempt, t.condition, t.success, t.outcome, t.duration_s, b.data"
    " from tick_batches b join trials t on t.id = b.trial_id"
    " order by t.participant_id, t.step_key, t.attempt, b.seq")
for *trial, blob in rows:
    digest.update(repr(trial).encode())
    for name, values in decode_batch(blob).items():
        digest.update(f"{name}:{values.dtype.str}:{len(values)}".encode())
        digest.update(values.tobytes())
print(digest.hexdigest())
PY
rm -rf "$(dirname "$DB")"
