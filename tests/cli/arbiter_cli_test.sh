#!/usr/bin/env bash
# `flare arbiter-labels` writes labelled failure episodes; `flare arbiter-eval` scores the oracle
# (labelled as the oracle, never as an MLLM) and the replay backend on them; bad input is refused.
set -euo pipefail
out="$1"
rm -rf "$out" && mkdir -p "$out"
flare="$FLARE_BIN/flare"

"$flare" arbiter-labels --out "$out/labels" --task threading_d0 --n 3 --frame_every 4 | tee "$out/labels.txt"
grep -q "labelled episodes" "$out/labels.txt"
test -s "$out/labels/labels.jsonl"
test -s "$out/labels/replay_synthetic.jsonl"
ls "$out"/labels/episodes/*.jpg > /dev/null

"$flare" arbiter-eval --labels "$out/labels/labels.jsonl" --backend oracle --out "$out/oracle.json" | tee "$out/oracle.txt"
grep -q "backend oracle (privileged simulator state; an upper bound, not an MLLM result)" "$out/oracle.txt"
grep -q "retry/reset accuracy      100.0%" "$out/oracle.txt"
/usr/bin/python3 - "$out/oracle.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
assert r["from_privileged_state"] is True, r
assert r["strategy"]["total"] == len(r["episodes"]) > 0, r["strategy"]
assert r["errors"] == 0
PY

"$flare" arbiter-eval --labels "$out/labels/labels.jsonl" --backend replay \
  --replay "$out/labels/replay_synthetic.jsonl" --out "$out/replay.json" | tee "$out/replay.txt"
grep -q "backend replay" "$out/replay.txt"
/usr/bin/python3 - "$out/replay.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
assert r["from_privileged_state"] is False
assert r["errors"] == 0 and r["undecided"] == 0, r
PY

if "$flare" arbiter-eval --labels "$out/labels/labels.jsonl" --backend claude 2> "$out/err.txt"; then
  echo "expected an unknown backend to fail" >&2; exit 1
fi
grep -q 'unknown backend "claude"' "$out/err.txt"
echo '{"episode_id": "x", "task_id": "threading_d0", "episode": "e.json", "label": {"recovery_strategy": "maybe"}}' > "$out/bad.jsonl"
if "$flare" arbiter-eval --labels "$out/bad.jsonl" --backend oracle 2> "$out/err2.txt"; then
  echo "expected a bad label to fail" >&2; exit 1
fi
grep -q 'bad.jsonl:1: label.recovery_strategy is "maybe"' "$out/err2.txt"
echo "arbiter cli ok"
