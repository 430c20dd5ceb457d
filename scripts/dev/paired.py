#!/usr/bin/python3
"""Paired comparison of two evaluations' episodes trial by trial (the same task, method and trial
have the same seed in every `flare eval` run with the same --seed): successes on each side, the
trials won by only one side, and the exact two-sided McNemar (binomial sign) p-value.

usage: scripts/dev/paired.py A.sqlite[:EVAL_ID] B.sqlite[:EVAL_ID] [--map=a=b,c=d]
  --map=a=b  compare method a of A with method b of B (default: each method with itself)
"""
import math
import sqlite3
import sys


def load(arg):
    path, _, eid = arg.partition(":")
    db = sqlite3.connect(path)
    q = "select evaluation_id, task, method, trial, outcome from episodes"
    rows = {}
    for e, task, method, trial, outcome in db.execute(q):
        if eid and e != eid:
            continue
        rows[(task, method, trial)] = outcome == "success"
    if not rows:
        sys.exit(f"{arg}: no episodes")
    return rows


def sign_test_p(b, c):
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    p = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * p)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    mapping = {}
    for a in sys.argv[1:]:
        if a.startswith("--map="):
            for pair in a[len("--map="):].split(","):
                x, y = pair.split("=")
                mapping[x] = y
    if len(args) != 2:
        sys.exit(__doc__)
    A, B = load(args[0]), load(args[1])
    cells = sorted({(t, m) for (t, m, _) in A})
    print("| task | method (A / B) | trials | A | B | only A | only B | p |")
    print("|---|---|---|---|---|---|---|---|")
    for task, m in cells:
        mb = mapping.get(m, m)
        trials = [k[2] for k in A if k[0] == task and k[1] == m and (task, mb, k[2]) in B]
        if not trials:
            continue
        a = [A[(task, m, t)] for t in trials]
        b = [B[(task, mb, t)] for t in trials]
        only_a = sum(x and not y for x, y in zip(a, b))
        only_b = sum(y and not x for x, y in zip(a, b))
        print(f"| {task} | {m} / {mb} | {len(trials)} | {sum(a)} | {sum(b)} | {only_a} | {only_b} | "
              f"{sign_test_p(only_a, only_b):.3f} |")


if __name__ == "__main__":
    main()
