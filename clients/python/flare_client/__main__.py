"""python3 -m flare_client: the client from a terminal or a Kubernetes Job.

    python3 -m flare_client eval --orchestrator HOST:PORT --id ID --tasks T1,T2 [--methods retry,oracle]
                                 [--trials 10] [--horizon 0] [--seed 0]
    python3 -m flare_client results --orchestrator HOST:PORT --id ID      (CSV rows on stdout)

`eval` starts or resumes the evaluation (the same id and request resume it after a dropped stream or a
restarted Job), prints one line per finished episode and the success rates, and exits 0 when it has
finished; 1 when a service failed, 2 for a rejected request.
"""
import argparse
import csv
import sys

from . import Farm, errors


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python3 -m flare_client", description="flare farm client")
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("eval", help="run (or resume) an evaluation")
    r = sub.add_parser("results", help="print an evaluation's episodes as CSV")
    for p in (e, r):
        p.add_argument("--orchestrator", required=True, help="host:port of flare-orchestrator")
        p.add_argument("--id", required=True, help="evaluation id")
        p.add_argument("--timeout_s", type=float, default=30.0, help="deadline of each unary call")
    e.add_argument("--tasks", required=True)
    e.add_argument("--methods", default="retry,oracle")
    e.add_argument("--trials", type=int, default=10)
    e.add_argument("--horizon", type=int, default=0)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--eval_timeout_s", type=float, default=24 * 3600.0)
    a = ap.parse_args(argv)
    farm = Farm(orchestrator=a.orchestrator, timeout_s=a.timeout_s,
                eval_timeout_s=getattr(a, "eval_timeout_s", 3600.0))
    try:
        if a.cmd == "eval":
            last = None
            for p in farm.run_evaluation(a.id, tasks=a.tasks.split(","), methods=a.methods.split(","),
                                         trials=a.trials, horizon=a.horizon, seed=a.seed):
                if p.latest and not p.finished:
                    x = p.latest
                    print(f"[{p.episodes_done}/{p.episodes_total}] {x['task']} {x['method']} trial {x['trial']}: "
                          f"{x['outcome']}", flush=True)
                last = p
            print(f"finished: {last.episodes_done} / {last.episodes_total} episodes")
            for rate in last.rates:
                print(f"{rate.task} {rate.method}: {rate.successes}/{rate.episodes} = {rate.success_rate:.3f}")
            return 0 if last.finished else 1
        rows = farm.results(a.id)
        w = csv.DictWriter(sys.stdout, fieldnames=list(rows[0]) if rows else ["evaluation_id"])
        w.writeheader()
        w.writerows(rows)
        return 0
    except ValueError as err:
        print(f"flare_client: {err}", file=sys.stderr)
        return 2
    except errors.FlareError as err:
        print(f"flare_client: {err}", file=sys.stderr)
        return 2 if isinstance(err, (errors.InvalidArgument, errors.NotFound, errors.AlreadyExists)) else 1
    finally:
        farm.close()


if __name__ == "__main__":
    sys.exit(main())
