#!/usr/bin/env bash
# The Table 1 rows of the tasks without shipped adapters, at reduced size: for each task, the
# pipeline's first three stages (its 10 source demos, N augmented demos with perturbation &
# bridging, a retry adapter on the shipped backbone), then the closed loop with the retry method
# (the oracle needs reset adapters these tasks do not have yet). Each task's results land in
# out/nine/<task>/eval (SQLite + report) and a line in out/nine/rows.csv.
#   scripts/nine_tasks.sh [N demos, default 200] [adapter steps, default 3000] [trials, default 50]
# Tasks: FLARE_TASKS="t1 t2 ..." (default: the six without shipped adapters).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-200} STEPS=${2:-3000} TRIALS=${3:-50}
BIN=${FLARE_BIN:-build/bin/flare}
MODEL=${FLARE_MODEL:-models/vla_lowdim}
OUT=out/nine
mkdir -p "$OUT"
CSV=$OUT/rows.csv
[[ -f $CSV ]] || echo "task,n_demos,adapter_steps,trials,successes,success_pct,wilson_lo,wilson_hi,pipeline_s,eval_s" > "$CSV"
for task in ${FLARE_TASKS:-stack_d1 stack_three_d1 coffee_d1 threading_d0 three_piece_assembly_d0 three_piece_assembly_d1}; do
  if grep -q "^$task," "$CSV"; then echo "$task: already measured"; continue; fi
  t0=$(date +%s.%N)
  $BIN pipeline --task "$task" --out "$OUT/$task" --backbone "$MODEL" --n "$N" --steps "$STEPS" \
      --until retry-adapter --workers 1 > "$OUT/$task.pipeline.log" 2>&1
  t1=$(date +%s.%N)
  $BIN eval --models "$OUT/$task/model" --tasks "$task" --methods retry --trials "$TRIALS" --concurrency 1 \
      --out "$OUT/$task/eval" --videos 1 > "$OUT/$task.eval.log" 2>&1
  t2=$(date +%s.%N)
  /usr/bin/python3 - "$task" "$N" "$STEPS" "$TRIALS" "$OUT/$task/eval/results.sqlite" "$t0" "$t1" "$t2" >> "$CSV" <<'PY'
import math, sqlite3, sys
task, n, steps, trials, db, t0, t1, t2 = sys.argv[1:]
rows = sqlite3.connect(db).execute(
    "SELECT outcome FROM episodes WHERE task = ? AND method = 'retry'", (task,)).fetchall()
k, m = sum(r[0] == "success" for r in rows), len(rows)
z = 1.959963984540054
p = k / m
den = 1 + z * z / m
c = (p + z * z / (2 * m)) / den
h = z * math.sqrt(p * (1 - p) / m + z * z / (4 * m * m)) / den
print(f"{task},{n},{steps},{m},{k},{100 * p:.1f},{100 * (c - h):.1f},{100 * (c + h):.1f},"
      f"{float(t1) - float(t0):.0f},{float(t2) - float(t1):.0f}")
PY
  tail -1 "$CSV"
done
