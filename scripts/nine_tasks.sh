#!/usr/bin/env bash
# The Table 1 rows of the tasks without shipped adapters, at reduced size. For each task: the
# pipeline's first three stages (its 10 source demos, N augmented demos with perturbation &
# bridging, a retry adapter on the shipped backbone), the same N demos without perturbation and a
# base adapter `<task>_noperturb` by the same recipe, then the closed loop with base, retry and
# retry; the oracle too on a task without reset skills (it can only call a scene unrecoverable
# there), since `flare eval` refuses the oracle for a task whose reset skills have no adapters.
# Each task's results land in out/nine/<task>/table1 (SQLite + report; not <task>/eval, which is
# the pipeline's own closed-loop stage's, run later by `flare pipeline --from mine`) and a line per
# method in out/nine/rows.csv.
#   scripts/nine_tasks.sh [N demos, default 200] [adapter steps, default 3000] [trials, default 50]
# Tasks: FLARE_TASKS="t1 t2 ..." (default: the six without shipped adapters); FLARE_WORKERS=N
# workers for the augmentations and the evaluation (default 1); FLARE_NINE_OUT another output
# directory than out/nine (a smoke run, 12 s: `FLARE_NINE_OUT=/tmp/nine FLARE_TASKS=stack_d1
# scripts/nine_tasks.sh 3 5 1`). Each family gets its shipped recipe (docs/results.md): stack and
# threading perturbation at every junction, stack_three at half of them, coffee and
# three_piece_assembly at half with held-object tracking (both data sets).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-200} STEPS=${2:-3000} TRIALS=${3:-50}
BIN=${FLARE_BIN:-build/bin/flare}
WORKERS=${FLARE_WORKERS:-1}
MODEL=${FLARE_MODEL:-models/vla_lowdim}

OUT=${FLARE_NINE_OUT:-out/nine}
mkdir -p "$OUT"
CSV=$OUT/rows.csv
[[ -f $CSV ]] || echo "task,method,n_demos,adapter_steps,trials,successes,success_pct,wilson_lo,wilson_hi,data_s,eval_s" > "$CSV"
for task in ${FLARE_TASKS:-stack_d1 stack_three_d1 coffee_d1 threading_d0 three_piece_assembly_d0 three_piece_assembly_d1}; do
  if grep -q "^$task," "$CSV"; then echo "$task: already measured"; continue; fi
  case $task in
    stack_three*) recipe=(--perturb_prob 0.5) base_recipe=() ;;
    coffee* | three_piece*) recipe=(--perturb_prob 0.5 --held_object_tracking) base_recipe=(--held-object-tracking) ;;
    *) recipe=() base_recipe=() ;;
  esac
  t0=$(date +%s.%N)
  $BIN pipeline --task "$task" --out "$OUT/$task" --backbone "$MODEL" --n "$N" --steps "$STEPS" \
      --until retry-adapter --workers "$WORKERS" "${recipe[@]}" > "$OUT/$task.pipeline.log" 2>&1
  if [[ ! -f $OUT/$task/model/adapters/${task}_noperturb/training_log.json ]]; then
    $BIN augment --src "$OUT/$task/source.hdf5" --out "$OUT/$task/base.hdf5" --n "$N" --seed 1 --workers "$WORKERS" \
        --no-perturb --overwrite "${base_recipe[@]}" > "$OUT/$task.base_data.log" 2>&1
    $BIN train --data "$OUT/$task/base.hdf5" --backbone "$OUT/$task/model" --adapter "${task}_noperturb" \
        --out "$OUT/$task/model/adapters/${task}_noperturb" --steps "$STEPS" --batch 256 --lr 1e-3 \
        --lr_schedule cosine --no_resume > "$OUT/$task.base_adapter.log" 2>&1
  fi
  METHODS=${FLARE_METHODS:-$(/usr/bin/python3 -c "import json,sys; print('base,retry' if json.load(open(sys.argv[1])).get('reset_skills') else 'base,retry,oracle')" "configs/tasks/$task.json")}
  t1=$(date +%s.%N)
  $BIN eval --models "$OUT/$task/model" --tasks "$task" --methods "$METHODS" --trials "$TRIALS" --concurrency "$WORKERS" \
      --out "$OUT/$task/table1" --videos 1 > "$OUT/$task.eval.log" 2>&1
  t2=$(date +%s.%N)
  /usr/bin/python3 - "$task" "$METHODS" "$N" "$STEPS" "$OUT/$task/table1/results.sqlite" "$t0" "$t1" "$t2" >> "$CSV" <<'PY'
import math, sqlite3, sys
task, methods, n, steps, db, t0, t1, t2 = sys.argv[1:]
z = 1.959963984540054
for method in methods.split(","):
    rows = sqlite3.connect(db).execute(
        "SELECT outcome FROM episodes WHERE task = ? AND method = ?", (task, method)).fetchall()
    k, m = sum(r[0] == "success" for r in rows), len(rows)
    p = k / m
    den = 1 + z * z / m
    c = (p + z * z / (2 * m)) / den
    h = z * math.sqrt(p * (1 - p) / m + z * z / (4 * m * m)) / den
    print(f"{task},{method},{n},{steps},{m},{k},{100 * p:.1f},{100 * (c - h):.1f},{100 * (c + h):.1f},"
          f"{float(t1) - float(t0):.0f},{float(t2) - float(t1):.0f}")
PY
  tail -n "$(tr ',' '\n' <<< "$METHODS" | wc -l)" "$CSV"
done
