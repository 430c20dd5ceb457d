"""Plots scripts/sensitivity.sh's results.csv: success (with Wilson 95% bars) and generation
efficiency against the perturbation's rotation r and translation t, one panel each.
    /usr/bin/python3 scripts/plot_sensitivity.py results.csv out.png TASK"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main(path, out, task):
    rows = list(csv.DictReader(open(path)))
    if not rows:
        sys.exit(f"{path}: no measurements")
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    # r varies at the default t (0.5 m), t at the default r (45 degrees).
    for ax, key, fixed_key, fixed, label in ((axes[0], "r_deg", "t_m", "0.5", "rotation r (degrees), t = 0.5 m"),
                                            (axes[1], "t_m", "r_deg", "45", "translation t (m), r = 45 deg")):
        sel = sorted((r for r in rows if r[fixed_key] == fixed), key=lambda r: float(r[key]))
        x = [float(r[key]) for r in sel]
        p = [100 * int(r["successes"]) / int(r["trials"]) for r in sel]
        lo = [pi - float(r["wilson_lo"]) for pi, r in zip(p, sel)]
        hi = [float(r["wilson_hi"]) - pi for pi, r in zip(p, sel)]
        eff = [100 * float(r["efficiency"]) for r in sel]
        ax.errorbar(x, p, yerr=[lo, hi], marker="o", capsize=4, label="policy success (Wilson 95%)")
        ax.plot(x, eff, marker="s", linestyle="--", label="generation efficiency")
        for xi, r in zip(x, sel):
            ax.annotate(f"n={r['trials']}", (xi, 2), ha="center", fontsize=8)
        ax.set_xlabel(label)
        ax.set_ylabel("%")
        ax.set_ylim(0, 105)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(f"{task}: sensitivity to the perturbation's r and t (retry adapters, flare rollout)")
    fig.tight_layout()
    fig.savefig(out + ".tmp.png", dpi=110)
    import os
    os.replace(out + ".tmp.png", out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
