#!/usr/bin/env bash
# The main job on the embedded defaults: records scripted demonstrations on every task
# (datasets under out/demos, one video per task under out/videos) and prints the success table.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/build.sh
mkdir -p out
./build/bin/flare demos --all --n "${FLARE_DEMOS_N:-20}" --out out/demos --video out/videos --overwrite
