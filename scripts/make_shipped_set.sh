#!/bin/bash
# Re-makes the default model set (models/vla_lowdim as shipped since session 16) into OUT_DIR:
# the hidden-256 backbone on the three tasks' expert demos, the six task adapters on their
# augmented data with replay of those demos, and the two reset skills. About 2 h for the backbone
# on one thread, then about 35 min for the eight adapters, two at a time (this 2-core machine).
# The backbone resumes from its checkpoint when the script is run again.
#
#   scripts/make_shipped_set.sh OUT_DIR
#
# The data files must exist (docs/results.md, "Models", has the command that makes each one);
# the cube C reset data is made here if missing. FLARE (default build/bin/flare) picks the binary.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: scripts/make_shipped_set.sh OUT_DIR}
F=${FLARE:-build/bin/flare}

EXPERT=(out/op/stack_d0_expert.hdf5 out/op/stack_three_d0_expert.hdf5 out/pol/coffee_d0_expert.hdf5)
DATA=(out/still/stack_d0.hdf5 out/still/stack_d0_noperturb.hdf5 out/still/stack_three_d0_pp50.hdf5
      out/still/stack_three_d0_noperturb.hdf5 out/cof/coffee_d0_trk_pp50.hdf5 out/s11/coffee_d0_trk_np.hdf5
      out/s11/lid/aug.hdf5)
missing=0
for f in "$F" "${EXPERT[@]}" "${DATA[@]}"; do
  if [ ! -e "$f" ]; then echo "make_shipped_set: missing $f (docs/results.md, \"Models\", has its command)" >&2; missing=1; fi
done
[ "$missing" = 0 ] || exit 2

mkdir -p "$OUT/adapters"
echo "== $(date +%T) backbone"
"$F" train --data "$(IFS=,; echo "${EXPERT[*]}")" --out "$OUT" --steps 50000 --batch 256 --lr 1e-3 \
  --lr_schedule cosine --hidden 256 --near_field_m 0.02 --still_cap_steps 10 --object_axes --threads 1 \
  --checkpoint_every 1000

C=out/s16/cubeC
if [ ! -e "$C/aug.hdf5" ]; then
  echo "== $(date +%T) cube C reset data"
  "$F" reset-assets --task stack_three_d0 --synthetic 30 --skill cubeC --out "$C"
  "$F" reset-demos --task stack_three_d0 --skill cubeC --assets "$C/assets" --n 20 --out "$C/src.hdf5" --overwrite
  "$F" augment --src "$C/src.hdf5" --out "$C/aug.hdf5" --n 500 --seed 1 --workers 1 --overwrite
fi

T=(--steps 6000 --batch 256 --lr 1e-3 --lr_schedule cosine --rank 16 --threads 1)
adapter() {  # NAME DATA [extra flags]
  local name=$1 data=$2
  shift 2
  echo "== $(date +%T) adapter $name"
  "$F" train --data "$data" --backbone "$OUT" --adapter "$name" --out "$OUT/adapters/$name" "${T[@]}" "$@"
}
queue_a() {
  adapter coffee_d0 out/cof/coffee_d0_trk_pp50.hdf5,out/pol/coffee_d0_expert.hdf5
  adapter stack_three_d0 out/still/stack_three_d0_pp50.hdf5,out/op/stack_three_d0_expert.hdf5
  adapter stack_d0 out/still/stack_d0.hdf5,out/op/stack_d0_expert.hdf5
  adapter coffee_d0_reset_coffee_machine_lid out/s11/lid/aug.hdf5 --reset_object coffee_machine_lid \
    --instruction "reset the coffee machine: open the lid" --own_action_norm
}
queue_b() {
  adapter coffee_d0_noperturb out/s11/coffee_d0_trk_np.hdf5,out/pol/coffee_d0_expert.hdf5
  adapter stack_three_d0_noperturb out/still/stack_three_d0_noperturb.hdf5,out/op/stack_three_d0_expert.hdf5
  adapter stack_d0_noperturb out/still/stack_d0_noperturb.hdf5,out/op/stack_d0_expert.hdf5
  adapter stack_three_d0_reset_cubeC "$C/aug.hdf5" --reset_object cubeC \
    --instruction "reset the blue cube: set it flat on the table within reach"
}
queue_a > "$OUT/adapters_a.log" 2>&1 &
a=$!
queue_b > "$OUT/adapters_b.log" 2>&1 &
b=$!
status=0
wait $a || status=1
wait $b || status=1  # both queues finish before a failure is reported
if [ "$status" != 0 ]; then echo "make_shipped_set: an adapter failed; see $OUT/adapters_a.log, $OUT/adapters_b.log" >&2; exit 1; fi
echo "== $(date +%T) done: $OUT (logs $OUT/adapters_a.log, $OUT/adapters_b.log)"
