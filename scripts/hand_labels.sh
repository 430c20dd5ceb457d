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
BACKEND=${FLARE_BACKEND:-oracle}
OUT=out/hand
# The labels describe the rollouts of the models shipped when they were made (session 13, commit
# 82e5549); a later models/vla_lowdim fails on other seeds in other ways, so those models are taken
# from git unless FLARE_MODEL names a set.
LABELS_COMMIT=82e5549
MODEL=${FLARE_MODEL:-$OUT/models_$LABELS_COMMIT/models/vla_lowdim}
if [[ -z ${FLARE_MODEL:-} && ! -f $MODEL/model.safetensors ]]; then
  mkdir -p "$OUT/models_$LABELS_COMMIT"
  git archive "$LABELS_COMMIT" models/vla_lowdim | tar -x -C "$OUT/models_$LABELS_COMMIT"
fi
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
  # A labelled failure that the re-made rollout no longer fails (the code changed since the labels
  # were made: since session 21 a cube knocked onto another face is picked again) has no episode
  # file; it is left out and named, not scored.
  : > "$OUT/$task/labels_hand.jsonl"
  gone=()
  while IFS= read -r line; do
    episode=$(sed -n 's/.*"episode": *"\([^"]*\)".*/\1/p' <<<"$line")
    if [[ -f $OUT/$task/$episode ]]; then
      printf '%s\n' "$line" >> "$OUT/$task/labels_hand.jsonl"
    else
      gone+=("$(basename "$episode" .json)")
    fi
  done < "$labels"
  if [[ ${#gone[@]} -gt 0 ]]; then
    echo "hand_labels: ${#gone[@]} labelled failures of $task succeed in the re-made rollouts and are left out: ${gone[*]}" >&2
  fi
  # shellcheck disable=SC2086
  $BIN arbiter-eval --labels "$OUT/$task/labels_hand.jsonl" --backend "$BACKEND" ${FLARE_BACKEND_ARGS:-} \
      --out "$OUT/$task/hand_vs_$BACKEND.json"
done
