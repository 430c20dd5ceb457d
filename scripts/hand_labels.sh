#!/usr/bin/env bash
# Table 5's hand-checked side: the failures of the shipped retry adapters, labelled by a person from
# their contact sheets (docs/hand_labels/<task>.jsonl), scored against a backend (the oracle by
# default; an MLLM backend once one is reachable: FLARE_BACKEND=openai plus its flags in
# FLARE_BACKEND_ARGS). The episodes are re-made by `flare mine` from the same seeds (the rollouts
# are deterministic), so only the labels are kept in the repository.
#   scripts/hand_labels.sh [task ...]   (default: every task with a labels file)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${FLARE_BIN:-build/bin/flare}
MODEL=${FLARE_MODEL:-models/vla_lowdim}
BACKEND=${FLARE_BACKEND:-oracle}
OUT=out/hand
declare -A EPISODES=([coffee_d0]=230 [stack_three_d0]=110 [stack_d0]=500)
tasks=("$@")
if [[ ${#tasks[@]} -eq 0 ]]; then
  for f in docs/hand_labels/*.jsonl; do tasks+=("$(basename "$f" .jsonl)"); done
fi
for task in "${tasks[@]}"; do
  labels=docs/hand_labels/$task.jsonl
  [[ -f $labels ]] || { echo "no hand labels for $task ($labels)" >&2; exit 2; }
  if [[ ! -d $OUT/$task/episodes ]]; then
    $BIN mine --task "$task" --model "$MODEL" --n "${EPISODES[$task]:-100}" --seed 300000 --out "$OUT/$task" \
        --episodes --image_size 160
  fi
  cp "$labels" "$OUT/$task/labels_hand.jsonl"
  # shellcheck disable=SC2086
  $BIN arbiter-eval --labels "$OUT/$task/labels_hand.jsonl" --backend "$BACKEND" ${FLARE_BACKEND_ARGS:-} \
      --out "$OUT/$task/hand_vs_$BACKEND.json"
done
