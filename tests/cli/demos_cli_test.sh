#!/usr/bin/env bash
# `flare demos` writes a robomimic dataset that h5py reads, refuses to overwrite it, rejects an
# unknown task by name, and records an mp4.
set -euo pipefail
out="$1"
rm -rf "$out" && mkdir -p "$out"
flare="$FLARE_BIN/flare"

"$flare" tasks | grep -qx stack_d0
"$flare" demos --task stack_d0 --n 2 --out "$out/stack_d0.hdf5" --video "$out/videos" | tee "$out/log.txt"
grep -q "2 successful demos" "$out/log.txt"
test -s "$out/videos/stack_d0_seed0.mp4"

# A second run must refuse the existing file and leave it intact.
if "$flare" demos --task stack_d0 --n 1 --out "$out/stack_d0.hdf5" 2> "$out/err.txt"; then
  echo "expected refusal to overwrite" >&2; exit 1
fi
grep -q "ALREADY_EXISTS" "$out/err.txt"

if "$flare" demos --task no_such_task --n 1 2> "$out/err2.txt"; then
  echo "expected an unknown task to fail" >&2; exit 1
fi
grep -q "unknown task 'no_such_task'" "$out/err2.txt"

FLARE_DATASET="$out/stack_d0.hdf5" /usr/bin/python3 -m pytest -q \
  "$(dirname "$0")/../python/test_dataset_h5py.py" -k real_dataset
/usr/bin/python3 - "$out/stack_d0.hdf5" <<'PY'
import sys, h5py, json
with h5py.File(sys.argv[1], "r") as f:
    data = f["data"]
    assert len(data.keys()) == 2, list(data.keys())
    demo = data["demo_0"]
    n = demo.attrs["num_samples"]
    assert demo["actions"].shape == (n, 7)
    assert demo["datagen_info/subtask_term_signals/grasp"][:].max() == 1, "the grasp signal must fire"
    assert demo["rewards"][-1] == 1.0, "a kept demo ends in success"
    assert "<mujoco" in demo.attrs["model_file"]
    assert json.loads(data.attrs["env_args"])["env_name"] == "Stack_D0"
print("1 passed, 0 failed")
PY
