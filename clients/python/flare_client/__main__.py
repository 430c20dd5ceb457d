"""python3 -m flare_client: the client from a terminal or a Kubernetes Job.

    python3 -m flare_client eval --orchestrator HOST:PORT --id ID --tasks T1,T2 [--methods retry,oracle]
                                 [--trials 10] [--horizon 0] [--seed 0]
    python3 -m flare_client results --orchestrator HOST:PORT --id ID      (CSV rows on stdout)
    Secured farms (both commands): [--tls_ca PEM] [--tls_server_name NAME] [--auth_token_file FILE]
    (the token defaults to $FLARE_AUTH_TOKEN).

`eval` starts or resumes the evaluation (the same id and request resume it after a dropped stream or a
restarted Job), prints one line per finished episode and the success rates, and exits 0 when it has
finished; 1 when a service failed, 2 for a rejected request.
"""
import argparse
import csv
import os
import sys

from . import Farm, errors


def _token(path):
    """The bearer token from `path`, else $FLARE_AUTH_TOKEN, else None (as the services read it)."""
    if path:
        with open(path) as f:
            token, source = f.read().strip(), f"--auth_token_file {path}"
    elif os.environ.get("FLARE_AUTH_TOKEN") is not None:
        token, source = os.environ["FLARE_AUTH_TOKEN"].strip(), "FLARE_AUTH_TOKEN"
    else:
        return None
    if not token:
        raise ValueError(f"{source} holds no token (only whitespace)")
    return token


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python3 -m flare_client", description="flare farm client")
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("eval", help="run (or resume) an evaluation")
    r = sub.add_parser("results", help="print an evaluation's episodes as CSV")
    for p in (e, r):
        p.add_argument("--orchestrator", required=True, help="host:port of flare-orchestrator")
        p.add_argument("--id", required=True, help="evaluation id")
        p.add_argument("--timeout_s", type=float, default=30.0, help="deadline of each unary call")
        p.add_argument("--tls_ca", default="", help="PEM roots of the orchestrator's certificate: use TLS")
        p.add_argument("--tls_server_name", default="", help="name checked against its certificate")
        p.add_argument("--auth_token_file", default="",
                       help="file holding the bearer token (default: $FLARE_AUTH_TOKEN, else none)")
    e.add_argument("--tasks", required=True)
    e.add_argument("--methods", default="retry,oracle")
    e.add_argument("--trials", type=int, default=10)
    e.add_argument("--horizon", type=int, default=0)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--eval_timeout_s", type=float, default=24 * 3600.0)
    a = ap.parse_args(argv)
    try:
        token = _token(a.auth_token_file)
        roots = open(a.tls_ca, "rb").read() if a.tls_ca else None
    except (OSError, ValueError) as err:
        print(f"flare_client: {err}", file=sys.stderr)
        return 2
    farm = Farm(orchestrator=a.orchestrator, timeout_s=a.timeout_s,
                eval_timeout_s=getattr(a, "eval_timeout_s", 3600.0), token=token, tls_roots=roots,
                tls_server_name=a.tls_server_name or None)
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
