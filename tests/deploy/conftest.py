"""The docker compose topology, run as local processes on loopback: services, commands and flags come
from `docker-compose config` (the resolved docker-compose.yml), with every port moved to a free one,
service names replaced by 127.0.0.1 and the model, results and evaluation size swapped for a tiny
test model and a short run. A real Prometheus (Debian's) scrapes them with deploy/prometheus's rules."""
import os
import shutil
import signal
import socket
import subprocess
import time
import urllib.parse
import urllib.request
import json

import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TASK = "coffee_d0"
SIM_REPLICAS = 2


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(args, ok=True, timeout=600, **kw):
    out = subprocess.run(args, capture_output=True, text=True, timeout=timeout, **kw)
    if ok:
        assert out.returncode == 0, f"{args}: {out.stderr}{out.stdout}"
    return out


@pytest.fixture(scope="session")
def bin_dir():
    d = os.environ.get("FLARE_BIN")
    assert d, "FLARE_BIN is not set: run through ctest (cmake/deploy.cmake sets it)"
    return d


@pytest.fixture(scope="session")
def compose():
    """docker-compose.yml resolved by Debian's docker-compose (defaults of its ${VAR:-x} filled in)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FLARE_EVAL", "FLARE_MODEL", "FLARE_ARBITER",
                                                                     "OPENAI_", "GEMINI_"))}
    r = run(["docker-compose", "-f", os.path.join(ROOT, "docker-compose.yml"), "config"], cwd=ROOT, env=env)
    return yaml.safe_load(r.stdout)


def flag_map(args):
    out = {}
    for a in args:
        assert a.startswith("--") and "=" in a, f"compose command argument {a!r} is not --flag=value"
        k, v = a[2:].split("=", 1)
        out[k] = v
    return out


def prom_query(port, expr, at=None):
    q = {"query": expr}
    if at is not None:
        q["time"] = str(at)
    url = f"http://127.0.0.1:{port}/api/v1/query?" + urllib.parse.urlencode(q)
    body = json.loads(urllib.request.urlopen(url, timeout=10).read())
    assert body["status"] == "success", body
    return body["data"]["result"]


def wait_for(pred, timeout_s, what):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="session")
def tiny_model(bin_dir, compose, tmp_path_factory):
    """A tiny model with the adapters the compose evaluation needs (named like the shipped model's:
    <task> and <task>_noperturb) and coffee_d0's base/retry/reset adapters for the fault evaluation."""
    d = tmp_path_factory.mktemp("model")
    flare = os.path.join(bin_dir, "flare")
    data = str(d / "sample.hdf5")
    run([os.path.join(bin_dir, "flare_write_sample_dataset"), data, "4"])
    model = d / "vla_tiny"
    run([flare, "train", "--data", data, "--out", str(model), "--steps", "10", "--batch", "16", "--hidden", "32",
         "--eval_every", "10"])
    tasks = flag_map(compose["services"]["orchestrator"]["command"])["eval_tasks"].split(",")
    names = [f"{TASK}_base", f"{TASK}_retry", f"{TASK}_reset_coffee_pod"]
    names += [n for t in tasks for n in (t, f"{t}_noperturb")]
    for a in names:
        run([flare, "train", "--data", data, "--out", str(model / "adapters" / a), "--backbone", str(model),
             "--adapter", a, "--rank", "2", "--steps", "5", "--batch", "16"])
    return model


class LocalFarm:
    """The running topology: .grpc[service] and .metrics[service] are lists of loopback addresses."""

    def __init__(self):
        self.procs, self.grpc, self.metrics, self.logs = [], {}, {}, {}
        self.prom_port = None
        self.eval_id = None
        self.eval_size = 0

    def stop(self):
        for name, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for name, p in self.procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="session")
def farm(bin_dir, compose, tiny_model, tmp_path_factory):
    d = tmp_path_factory.mktemp("farm")
    f = LocalFarm()
    services = compose["services"]
    # Every flare service's gRPC and metrics ports, as the compose file sets them, get free local ones.
    port_of = {}  # (service, compose port) -> local ports, one per replica
    replicas = {"sim": SIM_REPLICAS}
    for name in ("sim", "policy", "arbiter", "orchestrator"):
        flags = flag_map(services[name]["command"])
        for k in ("port", "metrics_port"):
            port_of[(name, flags[k])] = [free_port() for _ in range(replicas.get(name, 1))]
        f.grpc[name] = [f"127.0.0.1:{p}" for p in port_of[(name, flags["port"])]]
        f.metrics[name] = [f"127.0.0.1:{p}" for p in port_of[(name, flags["metrics_port"])]]

    def local_address(value):  # "policy:50052" -> "127.0.0.1:<its local port>" (all replicas, comma-joined)
        host, _, port = value.rpartition(":")
        assert (host, port) in port_of, f"compose refers to {value}, which no flare service serves"
        return ",".join(f"127.0.0.1:{p}" for p in port_of[(host, port)])

    # Prometheus first, so that it sees the evaluation from its first episode.
    with open(os.path.join(ROOT, "deploy", "prometheus", "prometheus.yml")) as fh:
        prom = yaml.safe_load(fh)
    jobs = {j["job_name"]: j for j in prom["scrape_configs"]}
    job_service = {"flare-sim": "sim", "flare-policy": "policy", "flare-arbiter": "arbiter",
                   "flare-orchestrator": "orchestrator"}
    assert set(jobs) == set(job_service), f"scrape jobs {sorted(jobs)}"
    prom["global"].update({"scrape_interval": "1s", "evaluation_interval": "1s"})
    prom["rule_files"] = [os.path.join(ROOT, "deploy", "prometheus", r) for r in prom["rule_files"]]
    prom["scrape_configs"] = [{"job_name": j, "static_configs": [{"targets": f.metrics[s]}]}
                              for j, s in job_service.items()]
    cfg = d / "prometheus.yml"
    cfg.write_text(yaml.safe_dump(prom))
    f.prom_port = free_port()
    plog = open(d / "prometheus.log", "w")
    f.procs.append(("prometheus", subprocess.Popen(
        ["prometheus", f"--config.file={cfg}", f"--storage.tsdb.path={d / 'tsdb'}",
         f"--web.listen-address=127.0.0.1:{f.prom_port}"], stdout=plog, stderr=subprocess.STDOUT)))

    def start(name, argv, replica=0):
        log = open(d / f"{name}{replica}.log", "w")
        f.logs[f"{name}{replica}"] = d / f"{name}{replica}.log"
        f.procs.append((name, subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)))

    try:
        for name in ("sim", "policy", "arbiter"):
            svc = services[name]
            flags = flag_map(svc["command"])
            for r in range(replicas.get(name, 1)):
                local = dict(flags, host="127.0.0.1", port=str(port_of[(name, flags["port"])][r]),
                             metrics_port=str(port_of[(name, flags["metrics_port"])][r]))
                if name == "policy":
                    assert local["model"] == "/models/vla_lowdim", "compose should default to models/vla_lowdim"
                    local["model"] = str(tiny_model)
                start(name, [os.path.join(bin_dir, f"flare-{name}")] + [f"--{k}={v}" for k, v in local.items()], r)
        for name in ("sim", "policy", "arbiter"):
            for addr in f.grpc[name]:
                run([os.path.join(bin_dir, "flare-health"), "--addr", addr, "--timeout_s", "60"])

        # The orchestrator: the compose entrypoint's wrapper gives --sim every replica; here the local ones.
        orch = services["orchestrator"]
        ep = orch["entrypoint"]
        assert ep[0] == "/usr/local/bin/flare-expand-replicas" and ep[3] == "--", ep
        flags = flag_map(orch["command"])
        flags[ep[1].lstrip("-")] = ep[2]
        for k in ("sim", "policy", "arbiter"):
            flags[k] = local_address(flags[k])
        flags.update(host="127.0.0.1", port=str(port_of[("orchestrator", flags["port"])][0]),
                     metrics_port=str(port_of[("orchestrator", flags["metrics_port"])][0]),
                     out_dir=str(d / "results"), eval_trials="2", eval_horizon="20")
        f.eval_id = flags["eval_id"]
        f.eval_size = 2 * len(flags["eval_tasks"].split(",")) * len(flags["eval_methods"].split(","))
        f.orch_flags = flags
        start("orchestrator", [os.path.join(bin_dir, os.path.basename(ep[4]))] +
              [f"--{k}={v}" for k, v in flags.items()])
        run([os.path.join(bin_dir, "flare-health"), "--addr", f.grpc["orchestrator"][0], "--timeout_s", "60"])
        yield f
    finally:
        f.stop()
        for name, p in f.procs:
            if p.returncode not in (0, -signal.SIGTERM):
                print(f"{name} exited with {p.returncode}")


@pytest.fixture(scope="session")
def client_module():
    import sys
    path = os.path.join(ROOT, "clients", "python")
    if path not in sys.path:
        sys.path.insert(0, path)
    import flare_client
    return flare_client


@pytest.fixture(scope="session")
def evaluated_farm(farm, client_module):
    """The farm after its start-up evaluation, plus one evaluation with a toppled pod (so that resets
    and adapter swaps happen), run through the Python client."""
    fc = client_module
    c = fc.Farm(orchestrator=farm.grpc["orchestrator"][0], sim=farm.grpc["sim"][0], policy=farm.grpc["policy"][0])

    def startup_done():
        try:
            return len(c.results(farm.eval_id)) >= farm.eval_size
        except fc.errors.NotFound:
            return False
    wait_for(startup_done, 300, f"the start-up evaluation '{farm.eval_id}' ({farm.eval_size} episodes)")
    # The start-up evaluation writes its reports after its last row; until then the farm is busy.
    def topple():
        try:
            return list(c.run_evaluation("topple", tasks=[TASK], methods=["oracle"], trials=1, horizon=60,
                                         faults=[fc.Fault(step=5, kind="topple", object="coffee_pod")]))
        except fc.errors.Unavailable as e:
            assert "another evaluation is running" in e.details, e
            return None
    progress = wait_for(topple, 120, "the farm to accept a second evaluation")
    farm.topple_progress = progress
    farm.evaluations = [farm.eval_id, "topple"]  # every evaluation run on this farm, for the metrics' totals
    farm.client = c
    # Two scrapes after the last episode, so that every series has its final value.
    time.sleep(3)
    yield farm
    c.close()
