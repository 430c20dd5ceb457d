#!/usr/bin/env bash
# Measures generation efficiency (docs/augmentation.md): every task with and without perturbation,
# then the coffee_d1 sensitivity grid. Usage:
#   tests/tools/augment_measure.sh FLARE_BIN SRC_DIR OUT_DIR ATTEMPTS GRID_ATTEMPTS
# SRC_DIR holds <task>.hdf5 source files (`flare demos --task T --n 10 --out SRC_DIR/T.hdf5`).
# One line per run goes to OUT_DIR/efficiency.txt and OUT_DIR/grid.txt (the `flare augment` summary).
# Optional environment: TASKS (the task list), SLOW_ATTEMPTS (attempts for the two assembly tasks,
# default ATTEMPTS), GRID=0 to skip the grid, TABLE=0 to skip the task table, GRID_FLAGS (extra
# `flare augment` options for the grid, e.g. --held-object-correction), GRID_SEED (default 200).
set -euo pipefail
flare="$1"; src="$2"; out="$3"; n="$4"; grid_n="$5"
mkdir -p "$out"
tasks="${TASKS:-stack_d0 stack_d1 stack_three_d0 stack_three_d1 coffee_d0 coffee_d1 threading_d0 three_piece_assembly_d0 three_piece_assembly_d1}"
for t in $tasks; do
  [ "${TABLE:-1}" = 0 ] && break
  k="$n"; case "$t" in three_piece_assembly_*) k="${SLOW_ATTEMPTS:-$n}";; esac
  for mode in perturb no-perturb; do
    flag=""; [ "$mode" = no-perturb ] && flag="--no-perturb"
    line=$("$flare" augment --src "$src/$t.hdf5" --attempts "$k" --workers 1 --seed 100 $flag --quiet | head -1)
    echo "$t $mode $line" >> "$out/efficiency.txt"
  done
done
for r in 15 30 45 60; do
  [ "${GRID:-1}" = 0 ] && break
  for tr in 0.1 0.3 0.5 0.7; do
    line=$("$flare" augment --src "$src/coffee_d1.hdf5" --attempts "$grid_n" --workers 1 --seed "${GRID_SEED:-200}" \
           --max-rot-deg "$r" --max-trans-m "$tr" ${GRID_FLAGS:-} --quiet | head -1)
    echo "coffee_d1 r=$r t=$tr $line" >> "$out/grid.txt"
  done
done
