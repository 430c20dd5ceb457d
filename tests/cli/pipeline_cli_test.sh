#!/usr/bin/env bash
# `flare pipeline` end to end at toy sizes on a toy backbone: every stage runs once and records
# itself, a second run skips them all, --from re-runs a stage and those after it, and bad options
# are refused by name before any work.
set -euo pipefail
out="$1"
rm -rf "$out" && mkdir -p "$out"
flare="$FLARE_BIN/flare"

source "$(dirname "$0")/toy_backbone.sh"
toy_backbone "$out/backbone"

small=(--task stack_three_d0 --backbone "$out/backbone" --n_source 2 --n 2 --steps 10 --batch 16 --mine 2
       --reset_demos 2 --synthetic 2 --trials 1 --skill_trials 1)
"$flare" pipeline "${small[@]}" --own_action_norm --out "$out/p" > "$out/run1.txt" 2> "$out/run1.err"
grep -q "all stages done" "$out/run1.err"
grep -q "stage 10/10 closed-loop" "$out/run1.err"

/usr/bin/python3 - "$out/p" <<'PY'
import json, os, sys, h5py, sqlite3
d = sys.argv[1]
p = json.load(open(os.path.join(d, "pipeline.json")))
assert p["complete"] and p["task"] == "stack_three_d0", p
names = [s["stage"] for s in p["stages"]]
assert names == ["source", "retry-data", "retry-adapter", "mine", "assets", "reset-demos", "reset-data",
                 "reset-adapters", "skill-eval", "closed-loop"], names
for s in p["stages"]:
    assert s["exit_code"] == 0 and s["seconds"] >= 0 and s["commands"], s
    assert os.path.exists(os.path.join(d, "stages", s["stage"] + ".json")), s["stage"]
# The files each stage hands to the next.
for f in ["source.hdf5", "retry.hdf5", "mine/summary.json", "reset_src_cubeC.hdf5", "reset_cubeC.hdf5",
          "model/adapters/stack_three_d0/adapter_config.json",
          "model/adapters/stack_three_d0_reset_cubeC/adapter_config.json", "eval/results.sqlite"]:
    assert os.path.exists(os.path.join(d, f)), f
with h5py.File(os.path.join(d, "retry.hdf5"), "r") as f:
    assert len(f["data"]) == 2
# Mining two toy episodes finds no tilted cube, so the skill's assets are synthetic, and said so.
assets = [s for s in p["stages"] if s["stage"] == "assets"][0]
assert assets["mined_assets"]["cubeC"] + assets["synthetic_assets"].get("cubeC", 0) > 0, assets
# With --own_action_norm the reset adapter is decoded with its own action statistics.
st = open(os.path.join(d, "model/adapters/stack_three_d0_reset_cubeC/adapter_model.safetensors"), "rb").read()
n = int.from_bytes(st[:8], "little")
meta = json.loads(st[8:8 + n])["__metadata__"]
assert len(json.loads(meta["flare_action_std"])) == 7 and meta["flare_reset_object"] == "cubeC", meta
rows = sqlite3.connect(os.path.join(d, "eval/results.sqlite")).execute("select count(*) from episodes").fetchone()
assert rows[0] == 2, rows
print("pipeline files ok")
PY

# A second run does nothing; --from re-runs that stage and the later ones only.
"$flare" pipeline "${small[@]}" --out "$out/p" > /dev/null 2> "$out/run2.err"
test "$(grep -c "done earlier" "$out/run2.err")" -eq 10
"$flare" pipeline "${small[@]}" --out "$out/p" --from skill-eval > /dev/null 2> "$out/run3.err"
test "$(grep -c "done earlier" "$out/run3.err")" -eq 8
grep -q "stage 9/10 skill-eval: 1 command" "$out/run3.err"

# --until stops after a stage; --held_object_tracking reaches the retry data's augmentation.
"$flare" pipeline "${small[@]}" --out "$out/u" --until retry-data --held_object_tracking > /dev/null 2> "$out/run4.err"
grep -q "stages done up to --until" "$out/run4.err"
test -e "$out/u/retry.hdf5" && test ! -e "$out/u/stages/retry-adapter.json"
grep -q -- '--overwrite --held-object-tracking"' "$out/u/stages/retry-data.json"
if grep -q -- '--held-object-tracking' "$out/p/stages/retry-data.json"; then echo 'tracking without the flag' >&2; exit 1; fi

# --replay_data: the task adapter trains on the retry data and on those demos too.
"$flare" pipeline "${small[@]}" --out "$out/r" --until retry-adapter --replay_data "$out/p/source.hdf5" > /dev/null 2> "$out/run5.err"
/usr/bin/python3 - "$out/r/model/adapters/stack_three_d0/training_log.json" "$out/r/retry.hdf5" "$out/p/source.hdf5" <<'PY'
import json, sys
data = json.load(open(sys.argv[1]))["data"]
assert data == [sys.argv[2], sys.argv[3]], data
PY
if grep -q -- 'source.hdf5' "$out/p/stages/retry-adapter.json"; then echo 'replay data without the flag' >&2; exit 1; fi

# Bad options.
set +e
"$flare" pipeline "${small[@]}" --out "$out/bad" --from polishing 2> "$out/err1.txt"; rc1=$?
"$flare" pipeline "${small[@]}" --out "$out/bad" --skills lid 2> "$out/err2.txt"; rc2=$?
"$flare" pipeline --task stack_three_d0 --out "$out/bad" --backbone "$out/nowhere" 2> "$out/err3.txt"; rc3=$?
"$flare" pipeline "${small[@]}" --out "$out/bad" --n 0 2> "$out/err4.txt"; rc4=$?
"$flare" pipeline "${small[@]}" --out "$out/bad" --until the-end 2> "$out/err5.txt"; rc5=$?
"$flare" pipeline "${small[@]}" --out "$out/bad" --replay_data "$out/nowhere.hdf5" 2> "$out/err6.txt"; rc6=$?
set -e
test "$rc1" -eq 1 && grep -q "no stage 'polishing'" "$out/err1.txt"
test "$rc2" -eq 1 && grep -q "stack_three_d0 has no reset skill 'lid'" "$out/err2.txt"
test "$rc3" -eq 1 && grep -q "no backbone at" "$out/err3.txt"
test "$rc4" -eq 1 && grep -q -- "--n must be >= 1, got 0" "$out/err4.txt"
test "$rc5" -eq 1 && grep -q -- "--until: no stage 'the-end'" "$out/err5.txt"
test "$rc6" -eq 1 && grep -q -- "--replay_data $out/nowhere.hdf5: no such file" "$out/err6.txt"
test ! -e "$out/bad/stages"
echo "pipeline cli ok"
