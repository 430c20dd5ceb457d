#!/bin/bash
# Makes the data files that scripts/make_shipped_set.sh trains on, each by the command recorded in
# docs/results.md ("Models"): the 500 expert demos of stack_d0, stack_three_d0 and coffee_d0, each
# task's 10 source demos, and from those its retry data (perturbation & bridging) and base data (the
# same generator without perturbation). A file that exists is kept, so the script resumes where it
# stopped. Two queues of one worker each run at once (24 min on this 2-core machine, session 24; the
# worker count is part of the recipe: augment's output depends on it); each file is written by
# the command under a temporary name and renamed, so a stopped run leaves no half file.
#
#   scripts/make_data_files.sh
#
# FLARE (default build/bin/flare) picks the binary; N (the demos per file, default 500) and
# OUT_ROOT (where the files go, default out) make a smoke run elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."
F=${FLARE:-build/bin/flare}
N=${N:-500}
R=${OUT_ROOT:-out}
[ -x "$F" ] || { echo "make_data_files: no binary at $F (scripts/build.sh makes it)" >&2; exit 2; }

make_file() {  # FILE COMMAND...: runs COMMAND ... --out FILE.tmp, then renames it
  local file=$1
  shift
  if [ -e "$file" ]; then echo "== $(date +%T) kept $file"; return 0; fi
  mkdir -p "$(dirname "$file")"
  local s
  s=$(date +%s)
  echo "== $(date +%T) making $file"
  "$F" "$@" --out "$file.tmp.hdf5" --overwrite > "$file.log" 2>&1 || {
    echo "make_data_files: $file failed; see $file.log" >&2
    return 1
  }
  mv "$file.tmp.hdf5" "$file"
  echo "== $(date +%T) $file in $(( $(date +%s) - s )) s: $(grep -a "written to" "$file.log" | tail -n 1)"
}

queue_a() {
  make_file "$R/op/stack_d0_expert.hdf5" demos --task stack_d0 --n "$N"
  make_file "$R/op/src_stack_d0.hdf5" demos --task stack_d0 --n 10
  make_file "$R/still/stack_d0.hdf5" augment --src "$R/op/src_stack_d0.hdf5" --n "$N" --seed 1 --workers 1
  make_file "$R/still/stack_d0_noperturb.hdf5" augment --src "$R/op/src_stack_d0.hdf5" --n "$N" --seed 1 --no-perturb --workers 1
  make_file "$R/cof/src_coffee_d0.hdf5" demos --task coffee_d0 --n 10
  make_file "$R/cof/coffee_d0_trk_pp50.hdf5" augment --src "$R/cof/src_coffee_d0.hdf5" --n "$N" --seed 1 \
    --perturb-prob 0.5 --held-object-tracking --workers 1
}
queue_b() {
  make_file "$R/op/stack_three_d0_expert.hdf5" demos --task stack_three_d0 --n "$N"
  make_file "$R/pol/coffee_d0_expert.hdf5" demos --task coffee_d0 --n "$N"
  make_file "$R/still/src_stack_three_d0.hdf5" demos --task stack_three_d0 --n 10
  make_file "$R/still/stack_three_d0_noperturb.hdf5" augment --src "$R/still/src_stack_three_d0.hdf5" --n "$N" --seed 1 \
    --no-perturb --workers 1
  make_file "$R/s19/st3_push.hdf5" augment --src "$R/still/src_stack_three_d0.hdf5" --n "$N" --seed 1 \
    --perturb-prob 0.5 --push-prob 0.5 --workers 1
  # queue_a makes the source demos; wait for them
  while [ ! -e "$R/cof/src_coffee_d0.hdf5" ]; do sleep 5; kill -0 "$a" 2> /dev/null || break; done
  make_file "$R/s11/coffee_d0_trk_np.hdf5" augment --src "$R/cof/src_coffee_d0.hdf5" --n "$N" --seed 1 \
    --no-perturb --held-object-tracking --workers 1
}

queue_a &
a=$!
queue_b &
b=$!
status=0
wait $a || status=1
wait $b || status=1
[ "$status" = 0 ] || { echo "make_data_files: a file failed (its .log beside it)" >&2; exit 1; }
echo "== $(date +%T) done"
