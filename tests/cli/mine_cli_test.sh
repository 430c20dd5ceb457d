#!/usr/bin/env bash
# Reset pipeline stages 1-2 from the CLI: a tiny policy's rollouts are kept (states, observations,
# actions) and every failure analysed by the oracle into the mined-failures file that stage 3
# (`flare reset-assets --from`) reads. Bad input is refused by name.
set -euo pipefail
out="$1"
rm -rf "$out" && mkdir -p "$out"
flare="$FLARE_BIN/flare"

source "$(dirname "$0")/toy_backbone.sh"
toy_backbone "$out/model"
"$flare" mine --task stack_three_d0 --model "$out/model" --adapter base --n 2 --workers 2 --out "$out/mine" \
  2> /dev/null | tee "$out/mine.txt"
grep -q "2 episodes (seeds 200000-200001)" "$out/mine.txt"

/usr/bin/python3 - "$out/mine" <<'PY'
import json, os, sys, h5py
d = sys.argv[1]
summary = json.load(open(os.path.join(d, "summary.json")))
assert summary["episodes"] == 2 and summary["backend"] == "oracle" and summary["from_privileged_state"], summary
lines = [json.loads(l) for l in open(os.path.join(d, "analyses.jsonl")) if l.strip()]
assert len(lines) == summary["failures"] - summary["analysis_errors"], (len(lines), summary)
resets = [json.loads(l) for l in open(os.path.join(d, "failures.jsonl")) if l.strip()]
assert resets == [l for l in lines if l["analysis"]["recovery_strategy"] == "reset"], resets
with h5py.File(os.path.join(d, "rollouts.hdf5"), "r") as f:
    demos = sorted(f["data"].keys())
    assert demos == ["demo_0", "demo_1"], demos
    for name in demos:
        g = f["data"][name]
        assert g["states"].shape[0] == g["actions"].shape[0] > 0, name
        assert g["actions"].shape[1] == 7
    assert json.loads(f["data"].attrs["env_args"])["env_name"] == "StackThree_D0"
    for l in lines:
        assert l["task_id"] == "stack_three_d0"
        assert l["demo"] in demos, l["demo"]
        assert os.path.exists(os.path.join(d, l["dataset"])), l["dataset"]
        assert l["analysis"]["backend"] == "oracle"
print("mined", len(lines), "failures")
PY

# With --fault every episode gets the fault at its step (the episode's own draw, as in `flare eval`),
# and the summary and every mined failure name it.
"$flare" mine --task stack_three_d0 --model "$out/model" --adapter base --n 2 --fault topple:3:cubeC \
  --out "$out/mine_fault" 2> /dev/null > "$out/mine_fault.txt"
/usr/bin/python3 - "$out/mine_fault" <<'PY'
import json, os, sys, h5py
d = sys.argv[1]
summary = json.load(open(os.path.join(d, "summary.json")))
assert summary["faults"] == [{"kind": "topple_object", "step": 3, "object": "cubeC", "magnitude": 0.1}], summary
lines = [json.loads(l) for l in open(os.path.join(d, "analyses.jsonl")) if l.strip()]
assert len(lines) == 2, lines  # a toy policy with cube C toppled at step 3 fails both
for l in lines:
    assert l["fault"]["faults"] == summary["faults"], l["fault"]
# The topple shows in the recorded poses: the same seeds without the fault ($out/mine) agree with
# these before step 3 (the fault comes just before its observation) and not after it.
import numpy as np
with h5py.File(os.path.join(d, "rollouts.hdf5"), "r") as f, \
     h5py.File(os.path.join(os.path.dirname(d), "mine", "rollouts.hdf5"), "r") as g:
    for name in ("demo_0", "demo_1"):
        a = f["data"][name]["datagen_info"]["object_poses"]["cubeC"][:]
        b = g["data"][name]["datagen_info"]["object_poses"]["cubeC"][:]
        assert np.allclose(a[:3], b[:3]), name
        assert np.abs(a[10, :3, :3] - b[10, :3, :3]).max() > 0.1, name
print("mined with a fault:", len(lines), "failures")
PY

# With --episodes every failure is also an arbiter episode file with its frames, and the oracle's
# analyses are a labels file that `flare arbiter-eval` scores (against itself: all right), and
# that `flare label-sheet` turns into one PNG per episode for hand labels.
"$flare" mine --task stack_three_d0 --model "$out/model" --adapter base --n 2 --out "$out/mine_ep" --episodes \
  --image_size 32 --frames_every 50 2> /dev/null | tee "$out/mine_ep.txt"
grep -Eq "episodes: .*mine_ep/episodes \(2 failures\), labels from oracle: .*labels_oracle.jsonl" "$out/mine_ep.txt"
test "$(ls "$out/mine_ep/episodes"/*.json | wc -l)" -eq 2
"$flare" label-sheet --episodes "$out/mine_ep/episodes" --out "$out/sheets" --columns 4 --scale 1 | tee "$out/sheets.txt"
test "$(grep -c "\.png: " "$out/sheets.txt")" -eq 2
/usr/bin/python3 - "$out/mine_ep" "$out/sheets" <<'PY'
import json, os, sys
d, sheets = sys.argv[1:]
labels = [json.loads(l) for l in open(os.path.join(d, "labels_oracle.jsonl")) if l.strip()]
for l in labels:
    ep = json.load(open(os.path.join(d, l["episode"])))
    assert ep["episode_id"] == l["episode_id"] and len(ep["frames"]) >= 2, ep["episode_id"]
    assert all("privileged" in f and "agentview_image" in f["images"] for f in ep["frames"])
    assert l["label"]["recovery_strategy"] in ("retry", "reset", "unrecoverable"), l
    assert l["fault"]["labelled_by"] == "oracle"
for name in os.listdir(os.path.join(d, "episodes")):
    if name.endswith(".json"):
        png = open(os.path.join(sheets, name[:-5] + ".png"), "rb").read(8)
        assert png == b"\x89PNG\r\n\x1a\n", name
print(len(labels), "oracle labels")
PY
if [ -s "$out/mine_ep/labels_oracle.jsonl" ]; then
  "$flare" arbiter-eval --labels "$out/mine_ep/labels_oracle.jsonl" --backend oracle 2> /dev/null | tee "$out/self.txt"
  grep -Eq "retry/reset accuracy +100.0%" "$out/self.txt"
fi

# Stage 3 reads what stage 2 wrote (exit 3: the file parsed and held no reset failure to cut out,
# which is what an untrained policy that never touches cube C leaves).
set +e
"$flare" reset-assets --task stack_three_d0 --from "$out/mine" --out "$out/assets" > "$out/assets.txt"; rc=$?
set -e
n_resets=$(grep -c . "$out/mine/failures.jsonl" || true)
if [ "$n_resets" -eq 0 ]; then test "$rc" -eq 3; else test "$rc" -eq 0 -o "$rc" -eq 3; fi
grep -q "failure assets of stack_three_d0" "$out/assets.txt"

# Stage 7b: a policy runs in a reset skill's own environment (failure scenes from assets).
"$flare" reset-assets --task stack_three_d0 --synthetic 1 --skill cubeC --out "$out/syn" > /dev/null
"$flare" rollout --task stack_three_d0 --reset_skill cubeC --assets "$out/syn/assets" --model "$out/model" \
  --adapter base --n 1 2> /dev/null | tee "$out/reset_rollout.txt"
grep -q "task stack_three_d0 adapter base: [01]/1 successes" "$out/reset_rollout.txt"

# The same skill from the mined failures' exact states (the arm where the failure left it), and
# with the arm moved home.
"$flare" rollout --task stack_three_d0 --reset_skill cubeC --assets "$out/syn/assets" --from_failures "$out/syn/mined" \
  --home_arm --settle --model "$out/model" --adapter base --n 1 2> /dev/null | tee "$out/from_failures.txt"
grep -Eq "starting from [1-9][0-9]* mined failure states, the arm moved home, settled with the arm held" "$out/from_failures.txt"
grep -q "task stack_three_d0 adapter base: [01]/1 successes" "$out/from_failures.txt"

# Bad input.
set +e
"$flare" rollout --task stack_three_d0 --model "$out/model" --home_arm --n 1 2> "$out/err5.txt"; rc5=$?
"$flare" rollout --task stack_three_d0 --model "$out/model" --settle --n 1 2> "$out/err13.txt"; rc13=$?
"$flare" rollout --task stack_three_d0 --model "$out/model" --from_failures "$out/nowhere" --n 1 2> "$out/err6.txt"; rc6=$?
"$flare" rollout --task stack_three_d0 --reset_skill cubeC --model "$out/model" --n 1 2> "$out/err4.txt"; rc4=$?
"$flare" mine --task stack_three_d0 --model "$out/model" --n 0 --out "$out/bad" 2> "$out/err1.txt"; rc1=$?
"$flare" mine --task stack_three_d0 --model "$out/model" --adapter nope --n 1 --out "$out/bad" 2> "$out/err2.txt"; rc2=$?
"$flare" mine --task stack_three_d0 --model "$out/model" --backend telepathy --n 1 --out "$out/bad" 2> "$out/err3.txt"; rc3=$?
"$flare" mine --task stack_three_d0 --model "$out/model" --n 1 --episodes --image_size 8 --out "$out/bad" 2> "$out/err7.txt"; rc7=$?
"$flare" label-sheet --episodes "$out/nowhere" --out "$out/bad_sheets" 2> "$out/err8.txt"; rc8=$?
"$flare" label-sheet --episode "$out/mine_ep/failures.jsonl" --out "$out/bad.png" 2> "$out/err9.txt"; rc9=$?
"$flare" label-sheet --episodes "$out/mine_ep/episodes" --out "$out/bad_sheets" --every 0 2> "$out/err10.txt"; rc10=$?
"$flare" mine --task stack_three_d0 --model "$out/model" --n 1 --fault wobble:3 --out "$out/bad" 2> "$out/err11.txt"; rc11=$?
"$flare" mine --task stack_three_d0 --model "$out/model" --n 1 --fault drop:5000 --out "$out/bad" 2> "$out/err12.txt"; rc12=$?
set -e
test "$rc1" -eq 2 && grep -q -- "--n, --workers and --frames_every must be at least 1" "$out/err1.txt"
test "$rc11" -eq 2 && grep -q "unknown kind 'wobble'" "$out/err11.txt"
test "$rc12" -eq 2 && grep -q -- "--fault step 5000 is past the .*-step horizon of stack_three_d0" "$out/err12.txt"
test "$rc2" -eq 1 && grep -q "adapter 'nope' is not loaded" "$out/err2.txt"
test "$rc3" -ne 0 && grep -q "telepathy" "$out/err3.txt"
test "$rc4" -ne 0 && grep -q -- "--reset_skill S and --assets DIR go together" "$out/err4.txt"
test "$rc5" -ne 0 && grep -q -- "--home_arm needs --from_failures DIR" "$out/err5.txt"
test "$rc13" -ne 0 && grep -q -- "--settle needs --from_failures DIR" "$out/err13.txt"
test "$rc6" -ne 0 && grep -q "nowhere/failures.jsonl" "$out/err6.txt"
test "$rc7" -eq 2 && grep -q -- "--image_size must be in \[16, 1024\] pixels, got 8" "$out/err7.txt"
test "$rc8" -eq 2 && grep -q "nowhere is not a folder" "$out/err8.txt"
test "$rc9" -ne 0 && grep -q "failures.jsonl" "$out/err9.txt"
test "$rc10" -eq 2 && grep -q "every must be >= 1, got 0" "$out/err10.txt"
echo "mine cli ok"
