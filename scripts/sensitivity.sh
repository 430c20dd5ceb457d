#!/usr/bin/env bash
# Sensitivity of the perturbation's rotation r (degrees) and translation t (metres): for each
# setting, augment the task's 10 source demos to N demos (generation efficiency), train a retry
# adapter on the backbone, and measure it with `flare rollout` (success, Wilson interval). Writes
# out/sensitivity/<task>/results.csv and sensitivity.png (plot: scripts/plot_sensitivity.py).
#   scripts/sensitivity.sh TASK SRC.hdf5 MODEL_DIR [N demos, default 500] [trials, default 100]
# Settings: FLARE_SETTINGS="r:t r:t ..." (default "15:0.5 45:0.5 90:0.5 45:0.25 45:1.0").
# Extra flags: FLARE_AUGMENT_ARGS for `flare augment` (coffee_d0's shipped recipe:
# "--perturb-prob 0.5 --held-object-tracking"), FLARE_TRAIN_ARGS for `flare train`. Two runs
# with disjoint FLARE_SETTINGS may share the task's results.csv (one line is appended per setting).
set -euo pipefail
cd "$(dirname "$0")/.."
TASK=$1 SRC=$2 MODEL=$3 N=${4:-500} TRIALS=${5:-100}
BIN=${FLARE_BIN:-build/bin/flare}
OUT=out/sensitivity/$TASK
mkdir -p "$OUT"
CSV=$OUT/results.csv
[[ -f $CSV ]] || echo "r_deg,t_m,attempts,successes_gen,efficiency,trials,successes,wilson_lo,wilson_hi,augment_s,train_s" > "$CSV"
for s in ${FLARE_SETTINGS:-15:0.5 45:0.5 90:0.5 45:0.25 45:1.0}; do
  r=${s%%:*} t=${s##*:}
  if grep -q "^$r,$t," "$CSV"; then echo "r $r t $t: already measured"; continue; fi
  data=$OUT/aug_r${r}_t${t}.hdf5 adapter=${TASK}_r${r}_t${t}
  t0=$(date +%s.%N)
  gen=$($BIN augment --src "$SRC" --out "$data" --n "$N" --seed 1 --workers 1 --quiet --overwrite --max-rot-deg "$r" --max-trans-m "$t" ${FLARE_AUGMENT_ARGS:-} | head -1)
  t1=$(date +%s.%N)
  $BIN train --data "$data" --backbone "$MODEL" --adapter "$adapter" --out "$MODEL/adapters/$adapter" \
      --steps 6000 --batch 256 --lr 1e-3 --lr_schedule cosine --threads 1 --no_resume ${FLARE_TRAIN_ARGS:-} > "$OUT/train_r${r}_t${t}.log" 2>&1
  t2=$(date +%s.%N)
  roll=$($BIN rollout --task "$TASK" --model "$MODEL" --adapter "$adapter" --n "$TRIALS" --workers 1 2>/dev/null | tail -1)
  # "task T: A attempts, S successes, generation efficiency E% ..." and "... k/n successes, p% (Wilson 95% [lo, hi]) ..."
  /usr/bin/python3 - "$r" "$t" "$gen" "$roll" "$t0" "$t1" "$t2" >> "$CSV" <<'PY'
import re, sys
r, t, gen, roll, t0, t1, t2 = sys.argv[1:]
a, s = re.search(r"(\d+) attempts, (\d+) successes", gen).groups()
k, n = re.search(r"(\d+)/(\d+) successes", roll).groups()
lo, hi = re.search(r"Wilson 95% \[([\d.]+), ([\d.]+)\]", roll).groups()
print(f"{r},{t},{a},{s},{int(s)/int(a):.4f},{n},{k},{lo},{hi},{float(t1)-float(t0):.0f},{float(t2)-float(t1):.0f}")
PY
  tail -1 "$CSV"
  rm -f "$data"
done
/usr/bin/python3 scripts/plot_sensitivity.py "$CSV" "$OUT/sensitivity.png" "$TASK"
