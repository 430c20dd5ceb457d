#!/bin/bash
# Re-makes a model set into OUT_DIR. `POD_BACKBONE=1 scripts/make_shipped_set.sh OUT_DIR` makes
# the default set, models/vla_lowdim as shipped since session 26 (below); with neither mode flag
# it makes the session-20 set (shipped in sessions 20-25; commit 6c76922's models/vla_lowdim): the
# session-16 backbone (hidden 256, the three tasks' expert demos), fine-tuned whole on those
# demos plus the three tasks' retry data; then the six task adapters on their augmented data with
# replay of the expert demos, and the two reset skills (cube C, the lid). On this 2-core machine:
# about 2 h for the session-16 backbone on one thread (skipped when INIT_DIR names one, e.g. commit
# c1dcff0's models/vla_lowdim), 23 min for the fine-tune, then about 35 min for the eight adapters,
# two at a time. The backbones and the fine-tune resume from their checkpoints when the
# script is run again (OUT_DIR/checkpoint is left in place: leave it out when the set is copied to
# models/).
#
#   scripts/make_shipped_set.sh OUT_DIR [INIT_DIR]
#
# WITH_POD=1 makes session 24's candidate set instead (not shipped; docs/results.md, "A pod skill
# with its own action normalisation, and on a backbone that saw the reset data"): the three reset
# skills' data first (cube C, the lid and the pod's 300 expert demos), the fine-tune on the six
# files plus those, on two threads (19 min), and a ninth adapter, the pod skill (rank 32, twice the
# steps, 16 min). Its pod skill succeeded 0/50 alone, so the rest of that set was not made.
#
# POD_BACKBONE=1 makes the session-26 set (shipped; docs/results.md, "The session-26 set"): the
# three reset skills' data first (one job per core), then a backbone trained from scratch on the
# three tasks' expert demos plus the 300 pod demos (session 25's probe recipe: the session-16 flags
# at 20000 steps, seed 1, two threads, about 80 min), then as WITH_POD=1 with that backbone as INIT
# (the fine-tune on two threads, 19 min; the nine adapters two at a time, 38 min). Since session 29
# the pod adapter comes after coffee_d0's and also learns from pods dropped mid-carry: 200 episodes
# of coffee_d0's adapter under `--fault drop:90` are mined, their pods standing out of the task's
# range cut into assets, and 2 x 150 expert demos made on them (about 5 min), the pod adapter on
# the 600 demos then taking about 20 min.
# It takes no INIT_DIR. Smoke run (about 1 min, session 30, after `N=10 scripts/make_data_files.sh`,
# 30 s, in a fresh clone): `POD_BACKBONE=1 BACKBONE_STEPS=20 FT_STEPS=20
# ADAPTER_STEPS=20 RESET_DIR=/tmp/rs RESET_AUG_N=3 POD_DEMOS=3 MINE_N=10 scripts/make_shipped_set.sh /tmp/ss`
# (its untrained coffee_d0 adapter leaves no pod standing out of range: the mined step writes no
# asset, says so and is skipped).
#
# The data files must exist (scripts/make_data_files.sh makes them, 24 min); the reset
# skills' data are made here if missing. FLARE (default build/bin/flare) picks the binary; FT_STEPS
# and ADAPTER_STEPS (default 10000 and 6000), RESET_DIR (default out/s20: cubeC/, lid/, pod/),
# RESET_AUG_N (the augmented demos per skill, default 500 for cube C and 200 for the lid),
# POD_DEMOS (the expert pod demos per seed, default 150), MINE_N (the episodes mined under the drop,
# default 200) and BACKBONE_STEPS (default 50000, or
# 20000 with POD_BACKBONE=1)
# shorten a smoke run.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: scripts/make_shipped_set.sh OUT_DIR [INIT_DIR]}
INIT=${2:-}
F=${FLARE:-build/bin/flare}
FT_STEPS=${FT_STEPS:-10000}
ADAPTER_STEPS=${ADAPTER_STEPS:-6000}

# Each task's expert demos, retry data (perturbation & bridging) and base data (the same
# generator without perturbation).
declare -A EXPERT=([stack_d0]=out/op/stack_d0_expert.hdf5 [stack_three_d0]=out/op/stack_three_d0_expert.hdf5
                   [coffee_d0]=out/pol/coffee_d0_expert.hdf5)
declare -A RETRY=([stack_d0]=out/still/stack_d0.hdf5 [stack_three_d0]=out/s19/st3_push.hdf5
                  [coffee_d0]=out/cof/coffee_d0_trk_pp50.hdf5)
declare -A BASE=([stack_d0]=out/still/stack_d0_noperturb.hdf5 [stack_three_d0]=out/still/stack_three_d0_noperturb.hdf5
                 [coffee_d0]=out/s11/coffee_d0_trk_np.hdf5)
WITH_POD=${WITH_POD:-0}
POD_BACKBONE=${POD_BACKBONE:-0}
if [ "$POD_BACKBONE" = 1 ]; then
  WITH_POD=1
  if [ -n "$INIT" ]; then echo "make_shipped_set: POD_BACKBONE=1 trains its own backbone; give no INIT_DIR" >&2; exit 2; fi
  BACKBONE_STEPS=${BACKBONE_STEPS:-20000}
else
  BACKBONE_STEPS=${BACKBONE_STEPS:-50000}
fi
RESET_DIR=${RESET_DIR:-out/s20}
C=$RESET_DIR/cubeC
L=$RESET_DIR/lid
P=$RESET_DIR/pod
missing=0
for f in "$F" "${EXPERT[@]}" "${RETRY[@]}" "${BASE[@]}"; do
  if [ ! -e "$f" ]; then echo "make_shipped_set: missing $f (scripts/make_data_files.sh makes it)" >&2; missing=1; fi
done
if [ -n "$INIT" ] && [ ! -e "$INIT/model.safetensors" ]; then
  echo "make_shipped_set: INIT_DIR $INIT holds no model.safetensors" >&2; missing=1
fi
[ "$missing" = 0 ] || exit 2
join() { local IFS=,; echo "$*"; }
wait_all() {  # MESSAGE PID...: waits for every job (all finish first), then fails with MESSAGE if one did
  local message=$1 status=0 pid
  shift
  for pid in "$@"; do wait "$pid" || status=1; done
  [ "$status" = 0 ] || { echo "make_shipped_set: $message" >&2; exit 1; }
}

mkdir -p "$OUT/adapters"

skill_data() {  # DIR TASK SKILL SYNTHETIC_FAILURES AUGMENTED_N [augment flags]
  local dir=$1 task=$2 skill=$3 synthetic=$4 n=$5
  shift 5
  [ -e "$dir/aug.hdf5" ] && return 0
  echo "== $(date +%T) $skill reset data"
  "$F" reset-assets --task "$task" --synthetic "$synthetic" --skill "$skill" --out "$dir"
  "$F" reset-demos --task "$task" --skill "$skill" --assets "$dir/assets" --n 20 --out "$dir/src.hdf5" --overwrite
  "$F" augment --src "$dir/src.hdf5" --out "$dir/aug.hdf5" --n "$n" --workers 1 --overwrite "$@"
}
pod_data() {  # the two-stage pod reset (stand it up, then set it into the task's range and go home):
  # expert demos on two seeds, not augmented (session 8's recipe)
  [ -e "$P/pod2s_b.hdf5" ] && return 0
  echo "== $(date +%T) coffee_pod reset data"
  "$F" reset-assets --task coffee_d0 --synthetic 30 --skill coffee_pod --out "$P"
  "$F" reset-demos --task coffee_d0 --skill coffee_pod --assets "$P/assets" --n "${POD_DEMOS:-150}" --seed 7 \
    --out "$P/pod2s_a.hdf5" --overwrite
  "$F" reset-demos --task coffee_d0 --skill coffee_pod --assets "$P/assets" --n "${POD_DEMOS:-150}" --seed 5007 \
    --out "$P/pod2s_b.hdf5" --overwrite
}
astray_data() {  # pods standing out of the task's range (session 29): mined under a drop mid-carry
  # with the set's own coffee_d0 adapter (stages 1-3), then expert demos on two seeds, as the pod's
  [ -e "$P/astray_b.hdf5" ] && return 0
  echo "== $(date +%T) coffee_pod reset data: pods dropped mid-carry"
  "$F" mine --task coffee_d0 --model "$OUT" --n "${MINE_N:-200}" --workers 1 --fault drop:90 --out "$P/mine_drop90"
  local rc=0
  "$F" reset-assets --task coffee_d0 --from "$P/mine_drop90" --out "$P/astray" --skill coffee_pod || rc=$?
  if [ "$rc" = 3 ]; then  # reset-assets wrote no asset: a smoke run's untrained adapter drops nothing
    echo "make_shipped_set: no pod was mined out of the task's range; the pod adapter learns without them"
    return 0
  fi
  [ "$rc" = 0 ] || { echo "make_shipped_set: reset-assets failed (exit $rc)" >&2; return "$rc"; }
  "$F" reset-demos --task coffee_d0 --skill coffee_pod --assets "$P/astray/assets" --n "${POD_DEMOS:-150}" --seed 7 \
    --out "$P/astray_a.hdf5" --overwrite
  "$F" reset-demos --task coffee_d0 --skill coffee_pod --assets "$P/astray/assets" --n "${POD_DEMOS:-150}" --seed 5007 \
    --out "$P/astray_b.hdf5" --overwrite
}
reset_data_a() {
  skill_data "$C" stack_three_d0 cubeC 30 "${RESET_AUG_N:-500}" --seed 1
  # The lid's recorded command gave augment no --seed (its default, 0).
  skill_data "$L" coffee_d0 coffee_machine_lid 20 "${RESET_AUG_N:-200}"
}

BB_FLAGS=(--batch 256 --lr 1e-3 --lr_schedule cosine --hidden 256 --near_field_m 0.02 --still_cap_steps 10
          --object_axes --checkpoint_every 1000)  # the session-16 backbone's
BB_DATA=("${EXPERT[stack_d0]}" "${EXPERT[stack_three_d0]}" "${EXPERT[coffee_d0]}")
if [ "$POD_BACKBONE" = 1 ]; then
  # Every reset skill's data first, one job per core (the backbone needs the pod demos), then the
  # backbone on both threads.
  reset_data_a > "$OUT/reset_data_a.log" 2>&1 &
  ra=$!
  pod_data >> "$OUT/reset_data_pod.log" 2>&1 &
  wait_all "the reset data failed; see $OUT/reset_data_*.log" $ra $!
  INIT=$OUT/pod_backbone
  BB_DATA+=("$P/pod2s_a.hdf5" "$P/pod2s_b.hdf5")
  echo "== $(date +%T) backbone from scratch on ${#BB_DATA[@]} files"
  "$F" train --data "$(join "${BB_DATA[@]}")" --out "$INIT" --steps "$BACKBONE_STEPS" "${BB_FLAGS[@]}" \
    --seed 1 --threads 2
elif [ -z "$INIT" ]; then
  INIT=$OUT/s16_backbone
  echo "== $(date +%T) session-16 backbone on ${#BB_DATA[@]} files"
  "$F" train --data "$(join "${BB_DATA[@]}")" --out "$INIT" --steps "$BACKBONE_STEPS" "${BB_FLAGS[@]}" --threads 1
fi

FT_DATA=("${EXPERT[stack_d0]}" "${EXPERT[stack_three_d0]}" "${EXPERT[coffee_d0]}"
         "${RETRY[stack_d0]}" "${RETRY[coffee_d0]}" "${RETRY[stack_three_d0]}")  # the order of the shipped run
if [ "$WITH_POD" = 1 ]; then
  # The reset data, one job per core, then the fine-tune on both threads with the reset data in it.
  reset_data_a >> "$OUT/reset_data_a.log" 2>&1 &
  ra=$!
  pod_data >> "$OUT/reset_data_pod.log" 2>&1 &
  wait_all "the reset data failed; see $OUT/reset_data_*.log" $ra $!
  FT_DATA+=("$C/aug.hdf5" "$L/aug.hdf5" "$P/pod2s_a.hdf5" "$P/pod2s_b.hdf5")
  echo "== $(date +%T) fine-tune of $INIT"
  "$F" train --data "$(join "${FT_DATA[@]}")" --init "$INIT" --out "$OUT" --steps "$FT_STEPS" --batch 256 \
    --lr 3e-4 --lr_schedule cosine --threads 2 --checkpoint_every 1000
else
  # The fine-tune on one core while the reset data are made on the other.
  echo "== $(date +%T) fine-tune of $INIT"
  "$F" train --data "$(join "${FT_DATA[@]}")" --init "$INIT" --out "$OUT" --steps "$FT_STEPS" --batch 256 \
    --lr 3e-4 --lr_schedule cosine --threads 1 --checkpoint_every 1000 &
  ft=$!
  reset_data_a > "$OUT/reset_data.log" 2>&1 &
  wait_all "the fine-tune or the reset data failed; see $OUT/reset_data.log" $ft $!
fi

T=(--steps "$ADAPTER_STEPS" --batch 256 --lr 1e-3 --lr_schedule cosine --rank 16 --threads 1)
adapter() {  # NAME DATA [extra flags]
  local name=$1 data=$2
  shift 2
  echo "== $(date +%T) adapter $name"
  "$F" train --data "$data" --backbone "$OUT" --adapter "$name" --out "$OUT/adapters/$name" "${T[@]}" "$@"
  rm -rf "$OUT/adapters/$name/checkpoint"
}
task_adapter() {  # TASK: on its retry data with replay of its expert demos
  adapter "$1" "${RETRY[$1]},${EXPERT[$1]}"
}
base_adapter() {  # TASK: on its base data with replay of its expert demos
  adapter "$1_noperturb" "${BASE[$1]},${EXPERT[$1]}"
}
lid_adapter() {
  adapter coffee_d0_reset_coffee_machine_lid "$L/aug.hdf5" --reset_object coffee_machine_lid \
    --instruction "reset the coffee machine: open the lid" --own_action_norm
}
# coffee_d0's adapters first (the ones a pod skill acts with), then the stack tasks'.
queue_a() {
  task_adapter coffee_d0
  if [ "$WITH_POD" = 1 ]; then  # the pod adapter: rank 32 and twice the steps (later flags win over T's);
    # since session 29 also on pods standing out of the task's range, mined with coffee_d0's adapter
    astray_data
    local pod_files="$P/pod2s_a.hdf5,$P/pod2s_b.hdf5"
    [ -e "$P/astray_b.hdf5" ] && pod_files="$pod_files,$P/astray_a.hdf5,$P/astray_b.hdf5"
    adapter coffee_d0_reset_coffee_pod "$pod_files" \
      --reset_object coffee_pod --instruction "reset the coffee pod: stand it upright on the table within reach" \
      --rank 32 --steps "$((2 * ADAPTER_STEPS))"
  fi
  task_adapter stack_three_d0
  task_adapter stack_d0
}
queue_b() {
  base_adapter coffee_d0
  lid_adapter
  base_adapter stack_three_d0
  base_adapter stack_d0
  adapter stack_three_d0_reset_cubeC "$C/aug.hdf5" --reset_object cubeC \
    --instruction "reset the blue cube: set it flat on the table within reach"
}
queue_a > "$OUT/adapters_a.log" 2>&1 &
a=$!
queue_b > "$OUT/adapters_b.log" 2>&1 &
wait_all "an adapter failed; see $OUT/adapters_a.log, $OUT/adapters_b.log" $a $!
echo "== $(date +%T) done: $OUT (logs $OUT/adapters_a.log, $OUT/adapters_b.log)"
