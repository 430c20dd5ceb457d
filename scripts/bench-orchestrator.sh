#!/usr/bin/env bash
# The orchestrator's benchmark (issue 6): one closed-loop control step over gRPC against the same
# loop in-process, episodes per hour, and the speed-up from one to two flare-sim replicas.
#   scripts/bench-orchestrator.sh [MODEL_DIR] [TASK] [TRIALS] [HORIZON]
# Starts flare-sim x2, flare-policy and flare-arbiter on free loopback ports, runs `flare eval` three
# times (in-process; gRPC with 1 replica at concurrency 1; gRPC with 2 replicas at concurrency 2) and
# prints the figures. Needs a built tree (scripts/build.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:-models/vla_lowdim}
TASK=${2:-stack_d0}
TRIALS=${3:-6}
HORIZON=${4:-200}
BIN=build/bin
OUT=$(mktemp -d /tmp/flare-bench-orch.XXXXXX)
port() { /usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT
S1=$(port); S2=$(port); P=$(port); A=$(port)
$BIN/flare-sim --host 127.0.0.1 --port "$S1" --metrics_port 0 >"$OUT/sim1.log" 2>&1 & PIDS+=($!)
$BIN/flare-sim --host 127.0.0.1 --port "$S2" --metrics_port 0 >"$OUT/sim2.log" 2>&1 & PIDS+=($!)
$BIN/flare-policy --host 127.0.0.1 --port "$P" --metrics_port 0 --model "$MODEL" >"$OUT/policy.log" 2>&1 & PIDS+=($!)
$BIN/flare-arbiter --host 127.0.0.1 --port "$A" --metrics_port 0 >"$OUT/arbiter.log" 2>&1 & PIDS+=($!)
sleep 3
common=(--tasks "$TASK" --methods retry --trials "$TRIALS" --horizon "$HORIZON" --videos 0 --out "$OUT")
echo "machine: $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg); model $MODEL; task $TASK; $TRIALS trials x $HORIZON steps max"
$BIN/flare eval "${common[@]}" --id inproc --concurrency 1 --models "$MODEL" 2>/dev/null | grep -E "^ran|^latency" | sed 's/^/in-process:        /'
$BIN/flare eval "${common[@]}" --id grpc1 --concurrency 1 --sim "127.0.0.1:$S1" --policy "127.0.0.1:$P" --arbiter "127.0.0.1:$A" 2>/dev/null | grep -E "^ran|^latency" | sed 's/^/gRPC, 1 replica:   /'
$BIN/flare eval "${common[@]}" --id grpc2 --concurrency 2 --sim "127.0.0.1:$S1,127.0.0.1:$S2" --policy "127.0.0.1:$P" --arbiter "127.0.0.1:$A" 2>/dev/null | grep -E "^ran|^latency" | sed 's/^/gRPC, 2 replicas:  /'
