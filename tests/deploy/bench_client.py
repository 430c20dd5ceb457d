"""Deployment benchmark (not a test): the health probe's cost and the Python client's step-by-step rate.

    FLARE_BIN=build-dep/bin FLARE_CLIENT_GEN_DIR=build-dep/python_gen /usr/bin/python3 tests/deploy/bench_client.py MODEL_DIR

Starts flare-sim and flare-policy on loopback (MODEL_DIR: a model with a coffee_d0 adapter) and prints
(a) the wall time of `flare-health` against the live sim and of starting the `flare` CLI binary (what a
probe as a CLI subcommand would cost), median of 15 each; (b) control steps per second of
Farm.episode on coffee_d0 without images and with 84x84 agentview frames (100 steps each, one run).
"""
import os
import signal
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "..", "clients", "python"))
from conftest import free_port  # noqa: E402
import flare_client  # noqa: E402


def median_wall(argv, n=15):
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        subprocess.run(argv, capture_output=True)
        t.append(time.perf_counter() - t0)
    return statistics.median(t)


def main():
    b, model = os.environ["FLARE_BIN"], sys.argv[1]
    ps, pp = free_port(), free_port()
    procs = [subprocess.Popen([f"{b}/flare-sim", "--host=127.0.0.1", f"--port={ps}", "--metrics_port=0"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
             subprocess.Popen([f"{b}/flare-policy", "--host=127.0.0.1", f"--port={pp}", "--metrics_port=0",
                               f"--model={model}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for p in (ps, pp):
            subprocess.run([f"{b}/flare-health", "--addr", f"127.0.0.1:{p}", "--timeout_s", "60"], check=True,
                           capture_output=True)
        probe = median_wall([f"{b}/flare-health", "--addr", f"127.0.0.1:{ps}"])
        cli = median_wall([f"{b}/flare", "tasks"])
        print(f"flare-health against flare-sim: {probe * 1e3:.1f} ms; `flare tasks` start-up: {cli * 1e3:.1f} ms; "
              f"ratio {cli / probe:.1f}")
        farm = flare_client.Farm(sim=f"127.0.0.1:{ps}", policy=f"127.0.0.1:{pp}")
        for camera in (None, "agentview_image"):
            with farm.episode("coffee_d0", seed=0, camera=camera) as ep:
                it = ep.steps(max_steps=100)
                next(it)  # the reset
                t0 = time.perf_counter()
                n = sum(1 for _ in it)
                dt = time.perf_counter() - t0
            print(f"Farm.episode coffee_d0, {'84x84 frames' if camera else 'no images'}: {n} steps, "
                  f"{n / dt:.1f} steps/s")
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=30)


if __name__ == "__main__":
    main()
