#!/usr/bin/env bash
# Builds everything and runs every test (GoogleTest through ctest, pytest through ctest).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/build.sh
cd build
ctest --output-on-failure -j "$(nproc)" --timeout 900
