# Sourced by the CLI tests: `toy_backbone DIR` records two stack_three_d0 expert demos into
# $out/demos.hdf5 and trains a tiny backbone on them into DIR (seconds; the tests must not depend
# on models/). Needs $flare and $out.
toy_backbone() {
  "$flare" demos --task stack_three_d0 --n 2 --workers 1 --out "$out/demos.hdf5" > /dev/null 2>&1
  "$flare" train --data "$out/demos.hdf5" --out "$1" --steps 20 --batch 16 --hidden 16 --chunk 4 > /dev/null 2>&1
}
