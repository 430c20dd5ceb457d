#!/usr/bin/env bash
# The main job on the embedded defaults: a short closed-loop FLARE evaluation with the shipped
# models. Builds what is missing, starts flare-sim (two replicas), flare-policy (models/vla_lowdim)
# and flare-arbiter (the oracle) on loopback, runs `flare eval` over gRPC and prints the results
# table and where the report, plots and videos are. Environment knobs:
#   FLARE_TASKS (default stack_d0), FLARE_TRIALS (default 10), FLARE_METHODS (default:
#   base,retry, plus oracle where every reset skill of the tasks has a shipped adapter), FLARE_MODEL (default models/vla_lowdim).
# Results accumulate in out/eval/results.sqlite; a rerun with the same model resumes (nothing is
# counted twice). The scripted-expert demo recorder of the foundation is `build/bin/flare demos --all`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/build.sh
BIN=build/bin
MODEL=${FLARE_MODEL:-models/vla_lowdim}
TASKS=${FLARE_TASKS:-stack_d0}
TRIALS=${FLARE_TRIALS:-10}
if [[ -z "${FLARE_METHODS:-}" ]]; then
  METHODS=base,retry
  all_reset=1
  # oracle (FLARE with the oracle monitor) runs where every reset skill of the task has its adapter;
  # a task without reset skills (stack_d0) qualifies: the monitor runs and has nothing to reset.
  for t in ${TASKS//,/ }; do
    for o in $(/usr/bin/python3 -c "import json,sys; print(' '.join(s['object'] for s in json.load(open(sys.argv[1]))['reset_skills']))" "configs/tasks/$t.json"); do
      [[ -d "$MODEL/adapters/${t}_reset_$o" ]] || all_reset=0
    done
  done
  [[ $all_reset == 1 ]] && METHODS=base,retry,oracle
else
  METHODS=$FLARE_METHODS
fi
mkdir -p out/eval/logs
port() { /usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT
S1=$(port); S2=$(port); P=$(port); A=$(port)
$BIN/flare-sim --host 127.0.0.1 --port "$S1" --metrics_port 0 >out/eval/logs/sim1.log 2>&1 & PIDS+=($!)
$BIN/flare-sim --host 127.0.0.1 --port "$S2" --metrics_port 0 >out/eval/logs/sim2.log 2>&1 & PIDS+=($!)
$BIN/flare-policy --host 127.0.0.1 --port "$P" --metrics_port 0 --model "$MODEL" >out/eval/logs/policy.log 2>&1 & PIDS+=($!)
$BIN/flare-arbiter --host 127.0.0.1 --port "$A" --metrics_port 0 >out/eval/logs/arbiter.log 2>&1 & PIDS+=($!)
# The evaluation id names the model's weights (this hash) and the whole spec (--id-from-spec adds
# its digest, runner options included), so a rerun of the same job resumes and a changed one, or
# one from a flare whose runner options changed, starts its own evaluation.
ID="main-$(cat "$MODEL"/model.safetensors "$MODEL"/adapters/*/adapter_model.safetensors 2>/dev/null | sha1sum | cut -c1-8)"
$BIN/flare eval --tasks "$TASKS" --methods "$METHODS" --trials "$TRIALS" --concurrency 2 --videos 1 \
  --sim "127.0.0.1:$S1,127.0.0.1:$S2" --policy "127.0.0.1:$P" --arbiter "127.0.0.1:$A" --out out/eval --id "$ID" --id-from-spec
