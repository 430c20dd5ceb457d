#!/usr/bin/python3
"""Plots the coffee_d1 sensitivity grid written by augment_measure.sh (grid.txt) as a PNG and prints
it as a markdown table:   augment_plot.py GRID_TXT[,GRID_TXT...] OUT_PNG   (counts of several runs add up)
Or prints the per-task efficiency table (efficiency.txt) beside MimicGen's published rates:
                          augment_plot.py --table EFFICIENCY_TXT"""
import re
import sys

# MimicGen's published generation success rates from 10 source demos (shared/design/TASKS.md).
MIMICGEN = {"stack_d0": 94.3, "stack_d1": 90.0, "stack_three_d0": 71.3, "stack_three_d1": 68.9,
            "coffee_d0": 78.2, "coffee_d1": 63.5, "threading_d0": 51.0,
            "three_piece_assembly_d0": 35.6, "three_piece_assembly_d1": 35.5}

if sys.argv[1] == "--table":
    runs = {}
    for line in open(sys.argv[2]):
        m = re.match(r"(\S+) (perturb|no-perturb) .*?(\d+) attempts, (\d+) successes.*?\[([\d.]+), ([\d.]+)\]", line)
        if m:
            runs[(m[1], m[2])] = (int(m[4]), int(m[3]), m[5], m[6])
    print("| task | MimicGen (published) | no perturbation (MimicGen procedure here) | with perturbation & bridging (r 45 deg, t 0.5 m) |")
    print("|---|---|---|---|")
    for t in MIMICGEN:
        cells = []
        for mode in ("no-perturb", "perturb"):
            if (t, mode) in runs:
                s, n, lo, hi = runs[(t, mode)]
                cells.append(f"{100.0 * s / n:.0f}% ({s}/{n}; [{float(lo):.0f}, {float(hi):.0f}])")
            else:
                cells.append("not measured")
        print(f"| {t} | {MIMICGEN[t]}% | " + " | ".join(cells) + " |")
    sys.exit(0)

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

rows = {}
for filename in sys.argv[1].split(","):
    for line in open(filename):
        m = re.search(r"r=(\d+) t=([\d.]+) .*?(\d+) attempts, (\d+) successes", line)
        if m:
            r, t, n, s = int(m[1]), float(m[2]), int(m[3]), int(m[4])
            s0, n0 = rows.get((r, t), (0, 0))
            rows[(r, t)] = (s0 + s, n0 + n)
rs = sorted({k[0] for k in rows})
ts = sorted({k[1] for k in rows})
print("| r \\ t | " + " | ".join(f"{t:.1f} m" for t in ts) + " |")
print("|---" * (len(ts) + 1) + "|")
for r in rs:
    cells = []
    for t in ts:
        s, n = rows.get((r, t), (0, 0))
        cells.append(f"{100.0 * s / n:.0f}% ({s}/{n})" if n else "-")
    print(f"| {r} deg | " + " | ".join(cells) + " |")
fig, ax = plt.subplots(figsize=(5.5, 4))
for r in rs:
    xs = [t for t in ts if (r, t) in rows]
    ys = [100.0 * rows[(r, t)][0] / rows[(r, t)][1] for t in xs]
    ax.plot(xs, ys, marker="o", label=f"r = {r} deg")
n = max(v[1] for v in rows.values())
ax.set_xlabel("maximum perturbation translation t (m)")
ax.set_ylabel("generation efficiency (%)")
ax.set_title(f"coffee_d1, {n} attempts per point", fontsize=10)
ax.set_ylim(0, 100)
ax.grid(alpha=0.3)
ax.legend()
fig.tight_layout()
fig.savefig(sys.argv[2], dpi=120)
