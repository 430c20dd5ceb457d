#!/usr/bin/python3
"""Where the hand goes after each stall kick, from `flare rollout --stall_kick K --trace DIR` traces.

A kick shows in a trace as a gap in its step column (the kick's steps and the observation that
triggered it are not traced). For each kick: does the hand hold still for K - 1 traced steps again
later, and how far is it then (or at the episode's end) from where it stalled before?

usage: scripts/dev/stall_traces.py DIR [K=30]
"""
import csv
import glob
import math
import statistics
import sys


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    trace_dir = sys.argv[1]
    k_still = int(sys.argv[2]) if len(sys.argv) > 2 else 30
    kicks = []
    episodes = set()
    for path in sorted(glob.glob(f"{trace_dir}/*.csv")):
        rows = list(csv.DictReader(open(path)))
        try:
            steps = [int(r["step"]) for r in rows]
            pos = [tuple(float(r[f"robot0_eef_pos_{i}"]) for i in range(3)) for r in rows]
            still = [float(r["robot0_eef_still_steps_0"]) for r in rows]
        except KeyError as e:
            sys.exit(f"{path}: no column {e}")
        for k in range(1, len(steps)):
            if steps[k] - steps[k - 1] <= 1:
                continue
            episodes.add(path)
            later = [j for j in range(k, len(steps)) if still[j] >= k_still - 1]
            j = later[0] if later else len(steps) - 1
            kicks.append((bool(later), math.dist(pos[k - 1], pos[j])))
    if not kicks:
        sys.exit(f"{trace_dir}: no kicks in the traces")
    again = [d for stalled, d in kicks if stalled]
    print(f"{len(kicks)} kicks in {len(episodes)} episodes; held still again after {len(again)}, "
          f"{sum(d < 0.02 for d in again)} of those within 2 cm of the stall before")
    d_cm = sorted(100 * d for _, d in kicks)
    print(f"distance from the stall before at the next stall or the episode's end: "
          f"{d_cm[0]:.0f}-{d_cm[-1]:.0f} cm, median {statistics.median(d_cm):.0f} cm")


if __name__ == "__main__":
    main()
