#!/usr/bin/env bash
# The reset pipeline's stages 3-5 from the CLI, then stage 6 on their output: synthetic failures
# -> failure assets -> reset demos (a MimicGen source) -> `flare augment` generates from it. Bad
# input is refused by name.
set -euo pipefail
out="$1"
rm -rf "$out" && mkdir -p "$out"
flare="$FLARE_BIN/flare"

"$flare" reset-assets --task stack_three_d0 --synthetic 3 --out "$out/st" | tee "$out/assets.txt"
grep -q "cubeC" "$out/assets.txt"
ls "$out"/st/assets/stack_three_d0_cubeC_*.json > /dev/null
test -s "$out/st/mined/failures.jsonl"

# Stage 3 again, from the mined failures the synthetic run wrote (the --from path).
"$flare" reset-assets --task stack_three_d0 --from "$out/st/mined" --out "$out/st2" > /dev/null
cmp <(cat "$out"/st/assets/*.json) <(cat "$out"/st2/assets/*.json)

"$flare" reset-demos --task stack_three_d0 --skill cubeC --assets "$out/st/assets" --n 2 \
  --out "$out/cubeC_src.hdf5" | tee "$out/demos.txt"
grep -q "written to" "$out/demos.txt"

/usr/bin/python3 - "$out/cubeC_src.hdf5" <<'PY'
import sys, h5py, json
with h5py.File(sys.argv[1], "r") as f:
    data = f["data"]
    kw = json.loads(data.attrs["env_args"])["env_kwargs"]
    assert kw["reset_skill"] == "cubeC", kw
    assert len(kw["failure_assets"]) >= 1
    demo = data["demo_0"]
    assert demo["datagen_info/subtask_term_signals/grasp"][:].max() == 1
    assert "cubeC" in demo["datagen_info/object_poses"]
    assert demo["rewards"][-1] == 1.0
print("reset source ok")
PY

# Stage 6: augmentation accepts the reset source and generates in the skill's failure scenes.
"$flare" augment --src "$out/cubeC_src.hdf5" --out "$out/cubeC_aug.hdf5" --n 1 --workers 1 --max-attempts 40 --quiet \
  | tee "$out/augment.txt"
grep -q "task stack_three_d0" "$out/augment.txt"
/usr/bin/python3 - "$out/cubeC_aug.hdf5" <<'PY'
import sys, h5py, json
with h5py.File(sys.argv[1], "r") as f:
    assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["reset_skill"] == "cubeC"
    assert len([k for k in f["data"].keys() if k.startswith("demo_")]) == 1
print("augmented reset demos ok")
PY

# Bad input, by name.
if "$flare" reset-demos --task stack_three_d0 --skill needle --assets "$out/st/assets" --n 1 --out "$out/x.hdf5" \
    2> "$out/err.txt"; then
  echo "expected an unknown skill to fail" >&2; exit 1
fi
grep -q "no failure assets of stack_three_d0 / needle" "$out/err.txt"
echo '{"flare_failure_asset": 1, "task_id": "stack_three_d0", "skill": "cubeC", "anchor": "cubeC", "objects": []}' \
  > "$out/st/assets/zz_bad.json"
if "$flare" reset-demos --task stack_three_d0 --skill cubeC --assets "$out/st/assets" --n 1 --out "$out/y.hdf5" \
    2> "$out/err2.txt"; then
  echo "expected a malformed asset to fail" >&2; exit 1
fi
grep -q "zz_bad.json: field 'objects': must be a non-empty list" "$out/err2.txt"
echo "reset cli ok"
