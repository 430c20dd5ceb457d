#!/usr/bin/python3
"""Plots the coffee_d1 sensitivity grid written by augment_measure.sh (grid.txt) as a PNG and prints
it as a markdown table.   augment_plot.py GRID_TXT OUT_PNG"""
import re
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

rows = {}
for line in open(sys.argv[1]):
    m = re.search(r"r=(\d+) t=([\d.]+) .*?(\d+) attempts, (\d+) successes", line)
    if m:
        r, t, n, s = int(m[1]), float(m[2]), int(m[3]), int(m[4])
        rows[(r, t)] = (s, n)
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
ax.set_title(f"coffee_d1: efficiency vs perturbation size ({n} attempts per point)")
ax.set_ylim(0, 100)
ax.grid(alpha=0.3)
ax.legend()
fig.tight_layout()
fig.savefig(sys.argv[2], dpi=120)
