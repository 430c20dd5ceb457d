#!/bin/bash
# Table 1's rows for tasks without shipped adapters at the shipped tasks' size (docs/results.md,
# "The other tasks at the shipped size"): for each task its 500 expert demos (replayed beside the
# augmented data, as the shipped adapters are trained), its 10 source demos, 500 retry demos
# (perturbation & bridging, the family's shipped recipe) and 500 base demos (the same generator
# without perturbation), a retry adapter and a base adapter `<task>_noperturb` (6000 x 256, rank
# 16, one thread each; coffee_d1's at rank 32 and 12000 steps, which lifted it from 3.5 / 8.0 to
# 10.5 / 13.5) on the shipped backbone, which never saw these tasks, and `flare eval` of
# base and retry at 200 trials. Two queues, one core each: the first makes the source and retry
# demos, the retry adapter and its evaluation; the second the expert and base demos, the base
# adapter and its evaluation. Then FLARE with the oracle on every task given whose reset skills
# have adapters (the d1 tasks take their d0 variant's: stack_three_d1 cube C's, coffee_d1 the lid's
# and the pod's; threading_d0's tripod has none, so it gets no oracle row), and base and retry
# under the arm pushed at step 100, both at 200 trials on two workers.
#
#   scripts/full_size_tasks.sh OUT_DIR
#
# TASKS (default "stack_d1 stack_three_d1 coffee_d1"), N (demos per file, 500), STEPS (adapter
# steps, 6000) and TRIALS (200) make other runs; FLARE (default build/bin/flare) picks the binary,
# MODEL (default models/vla_lowdim) the set copied to OUT_DIR/m, without the given tasks' adapters
# (the shipped set holds them since session 31), so they are re-made. Files and adapters that
# exist under OUT_DIR are kept, so a stopped run resumes. Session 31 ran these commands for the
# three d1 tasks into out/s31 (on this 2-core machine 54 min for the data, adapters and base and
# retry rows, then 3 min for the oracle row and 5.5 min for the pushes), then for threading_d0
# (16.5 min, then 2 min for its pushes), then coffee_d1's two adapters again at rank 32 (20 min
# each, side by side); the eight adapters are the shipped ones. Smoke run
# (15 s): `TASKS=stack_d1 N=3 STEPS=5 TRIALS=2 scripts/full_size_tasks.sh /tmp/fst`.
set -uo pipefail
cd "$(dirname "$0")/.."
O=${1:?usage: scripts/full_size_tasks.sh OUT_DIR}
F=${FLARE:-build/bin/flare}
M=$O/m
N=${N:-500}
STEPS=${STEPS:-6000}
TRIALS=${TRIALS:-200}
TASKS=${TASKS:-stack_d1 stack_three_d1 coffee_d1}
D=$O/data
[ -x "$F" ] || { echo "full_size_tasks: no binary at $F (scripts/build.sh makes it)" >&2; exit 2; }
mkdir -p "$D" "$O/log"
if [ ! -d "$M" ]; then  # a fresh copy without the given tasks' adapters (the shipped set holds them), so they are re-made
  cp -r "${MODEL:-models/vla_lowdim}" "$M"
  for t in $TASKS; do rm -rf "${M:?}/adapters/$t" "$M/adapters/${t}_noperturb"; done
fi

mk() {  # FILE COMMAND...: runs COMMAND ... --out FILE.tmp.hdf5, then renames it
  local file=$1
  shift
  if [ -e "$file" ]; then echo "== $(date +%T) kept $file"; return 0; fi
  local s
  s=$(date +%s)
  echo "== $(date +%T) making $file"
  rm -f "$file.failed"
  "$F" "$@" --out "$file.tmp.hdf5" --overwrite > "$file.log" 2>&1 ||
    { echo "== FAILED $file (see $file.log)"; touch "$file.failed"; return 1; }
  mv "$file.tmp.hdf5" "$file"
  echo "== $(date +%T) $file in $(( $(date +%s) - s )) s: $(grep -a "written to" "$file.log" | tail -n 1)"
}
wait_for() {  # FILE: the other queue's file; fails once that queue failed to make it
  while [ ! -e "$1" ]; do
    [ -e "$1.failed" ] && { echo "== $(date +%T) not waiting: $1 failed"; return 1; }
    sleep 5
  done
}
retry_recipe() {  # the family's shipped retry recipe (docs/results.md, "Models")
  case $1 in
    stack_three*) echo "--perturb-prob 0.5 --push-prob 0.5" ;;
    coffee* | three_piece*) echo "--perturb-prob 0.5 --held-object-tracking" ;;
    *) echo "" ;;
  esac
}
base_recipe() { case $1 in coffee* | three_piece*) echo "--held-object-tracking" ;; *) echo "" ;; esac; }
adapter_recipe() {  # coffee_d1's adapters at rank 32 and twice the steps (later flags win)
  case $1 in coffee_d1*) echo "--rank 32 --steps $((2 * STEPS))" ;; *) echo "" ;; esac
}
adapter() {  # NAME DATA
  local name=$1 data=$2
  if [ -e "$M/adapters/$name/adapter_model.safetensors" ]; then echo "== kept adapter $name"; return 0; fi
  local s
  s=$(date +%s)
  echo "== $(date +%T) adapter $name"
  "$F" train --data "$data" --backbone "$M" --adapter "$name" --out "$M/adapters/$name" --steps "$STEPS" --batch 256 \
    --lr 1e-3 --lr_schedule cosine --rank 16 --threads 1 $(adapter_recipe "$name") > "$O/log/$name.train.log" 2>&1 ||
    { echo "== FAILED adapter $name"; return 1; }
  rm -rf "$M/adapters/$name/checkpoint"
  echo "== $(date +%T) adapter $name in $(( $(date +%s) - s )) s"
}
ev() {  # OUT ARGS...: flare eval into O/OUT
  local out=$1
  shift
  local s
  s=$(date +%s)
  echo "== $(date +%T) eval $out: $*"
  "$F" eval --models "$M" --trials "$TRIALS" --out "$O/$out" "$@" > "$O/log/$out.log" 2>&1 || echo "== FAILED eval $out"
  echo "== $(date +%T) eval $out in $(( $(date +%s) - s )) s"
}
queue_a() {
  for t in $TASKS; do
    # shellcheck disable=SC2046
    mk "$D/${t}_src.hdf5" demos --task "$t" --n 10 &&
      mk "$D/${t}_retry.hdf5" augment --src "$D/${t}_src.hdf5" --n "$N" --seed 1 --workers 1 $(retry_recipe "$t") &&
      wait_for "$D/${t}_expert.hdf5" &&
      adapter "$t" "$D/${t}_retry.hdf5,$D/${t}_expert.hdf5" &&
      ev "eval_${t}_retry" --tasks "$t" --methods retry --concurrency 1
  done
}
queue_b() {
  for t in $TASKS; do
    # shellcheck disable=SC2046
    mk "$D/${t}_expert.hdf5" demos --task "$t" --n "$N" &&
      wait_for "$D/${t}_src.hdf5" &&
      mk "$D/${t}_base.hdf5" augment --src "$D/${t}_src.hdf5" --n "$N" --seed 1 --no-perturb --workers 1 $(base_recipe "$t") &&
      adapter "${t}_noperturb" "$D/${t}_base.hdf5,$D/${t}_expert.hdf5" &&
      ev "eval_${t}_base" --tasks "$t" --methods base --concurrency 1
  done
}
queue_a > "$O/log/queue_a.log" 2>&1 &
queue_b > "$O/log/queue_b.log" 2>&1 &
wait
grep -h "^== " "$O/log/queue_a.log" "$O/log/queue_b.log"
if grep -q "^== FAILED" "$O/log/queue_a.log" "$O/log/queue_b.log"; then
  echo "full_size_tasks: a step failed (above); the oracle and push rows are not run" >&2
  exit 1
fi

# The oracle, where every reset skill of the task has an adapter (a d1 task borrows its d0
# variant's: `flare eval` takes <family>_d0_reset_<object> when <task>_reset_<object> is missing),
# and the pushes.
oracle_tasks=()
for t in $TASKS; do
  ok=1
  for s in $(/usr/bin/python3 -c "import json,sys; print(' '.join(k['object'] for k in json.load(open(sys.argv[1]))['reset_skills']))" "configs/tasks/$t.json"); do
    [ -d "$M/adapters/${t}_reset_$s" ] || [ -d "$M/adapters/${t%_d1}_d0_reset_$s" ] || ok=0
  done
  [ "$ok" = 1 ] && oracle_tasks+=("$t")
done
all=$(echo $TASKS | tr ' ' ',')
if [ ${#oracle_tasks[@]} -gt 0 ]; then
  ev eval_oracle_$(echo "${oracle_tasks[*]}" | tr ' ' '_') --tasks "$(echo "${oracle_tasks[*]}" | tr ' ' ',')" --methods oracle --concurrency 2
fi
ev eval_push100_$(echo $TASKS | tr ' ' '_') --tasks "$all" --methods base,retry --fault push_arm:100 --concurrency 2
echo "== $(date +%T) done"
