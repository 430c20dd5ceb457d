"""The closed loop end to end on loopback with the real services: two flare-sim replicas, flare-policy
serving a tiny model made by `flare train`, flare-arbiter with the oracle, driven by `flare eval` and
by the flare-orchestrator binary through Python stubs generated from proto/ at test time. Checks the
SQLite results, the reports, the reset path under a fault, resume after a kill -9, and bad input."""
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
import urllib.request

import grpc
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TASK = "coffee_d0"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(args, ok=True):
    out = subprocess.run(args, capture_output=True, text=True, timeout=600)
    if ok:
        assert out.returncode == 0, out.stderr + out.stdout
    return out


@pytest.fixture(scope="module")
def farm(tmp_path_factory):
    bin_dir = os.environ.get("FLARE_BIN")
    if not bin_dir:
        pytest.skip("FLARE_BIN is not set (ctest sets it)")
    d = tmp_path_factory.mktemp("e2e")
    flare = os.path.join(bin_dir, "flare")
    data = str(d / "sample.hdf5")
    run([os.path.join(bin_dir, "flare_write_sample_dataset"), data, "4"])
    run([flare, "train", "--data", data, "--out", str(d / "model"), "--steps", "10", "--batch", "16", "--hidden",
         "32", "--eval_every", "10"])
    for a in (f"{TASK}_base", f"{TASK}_retry", f"{TASK}_reset_coffee_pod"):
        run([flare, "train", "--data", data, "--out", str(d / "model" / "adapters" / a), "--backbone",
             str(d / "model"), "--adapter", a, "--rank", "2", "--steps", "5", "--batch", "16"])
    procs, ports = [], {}
    def start(name, binary, *flags):
        port = free_port()
        ports[name] = port
        procs.append(subprocess.Popen([os.path.join(bin_dir, binary), f"--port={port}", "--metrics_port=0",
                                       "--host=127.0.0.1", *flags], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        grpc.channel_ready_future(grpc.insecure_channel(f"127.0.0.1:{port}")).result(timeout=60)
    start("sim1", "flare-sim")
    start("sim2", "flare-sim")
    start("policy", "flare-policy", f"--model={d / 'model'}")
    start("arbiter", "flare-arbiter")
    remote = ["--sim", f"127.0.0.1:{ports['sim1']},127.0.0.1:{ports['sim2']}", "--policy",
              f"127.0.0.1:{ports['policy']}", "--arbiter", f"127.0.0.1:{ports['arbiter']}"]
    yield {"bin": bin_dir, "flare": flare, "dir": d, "remote": remote, "ports": ports}
    for p in procs:
        p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()


def rows(db, eval_id):
    with sqlite3.connect(db) as c:
        return c.execute("SELECT task, method, trial, seed, outcome, resets_started, events_json, worker FROM episodes "
                         "WHERE evaluation_id = ? ORDER BY method, trial", (eval_id,)).fetchall()


def test_eval_over_grpc_stores_every_episode_and_writes_reports(farm):
    out = farm["dir"] / "out"
    r = run([farm["flare"], "eval", "--tasks", TASK, "--methods", "base,retry,oracle", "--trials", "2", "--horizon",
             "20", "--out", str(out), "--id", "main", "--videos", "1", *farm["remote"]])
    assert "| method | coffee_d0 | mean |" in r.stdout
    got = rows(out / "results.sqlite", "main")
    assert len(got) == 6
    assert {(g[1], g[2]) for g in got} == {(m, t) for m in ("base", "retry", "oracle") for t in (0, 1)}
    assert all(g[4] in ("success", "failure") for g in got)
    # Every method met the same scene for a trial: the seed depends on (task, trial) only.
    assert len({g[3] for g in got if g[2] == 0}) == 1
    # Both replicas served episodes.
    assert len({g[7] for g in got}) == 2
    for f in ("report.md", "results.json", "results.csv", "success.png"):
        assert (out / "main" / f).stat().st_size > 0
    assert (out / "main" / "videos" / f"{TASK}_oracle_trial0.mp4").stat().st_size > 0


def test_a_toppled_pod_swaps_in_its_reset_skill(farm):
    out = farm["dir"] / "out"
    run([farm["flare"], "eval", "--tasks", TASK, "--methods", "oracle", "--trials", "1", "--horizon", "60",
         "--fault", "topple:5:coffee_pod", "--reset-budget", "20", "--out", str(out), "--id", "topple", "--videos",
         "0", *farm["remote"]])
    (g,) = rows(out / "results.sqlite", "topple")
    assert g[5] >= 1
    assert '"trigger":"ood_confirmed"' in g[6] and '"object":"coffee_pod"' in g[6]


def test_resume_after_kill_loses_and_duplicates_nothing(farm):
    out = farm["dir"] / "resume"
    args = [farm["flare"], "eval", "--tasks", TASK, "--methods", "retry", "--trials", "4", "--horizon", "40",
            "--concurrency", "1", "--out", str(out), "--id", "r", "--videos", "0", *farm["remote"]]
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    db = out / "results.sqlite"
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            if db.exists() and len(rows(db, "r")) >= 1:
                break
        except sqlite3.OperationalError:
            pass  # the file exists before its tables do: the eval is still opening it
        time.sleep(0.2)
    p.kill()
    p.wait()
    before = len(rows(db, "r"))
    assert 1 <= before < 4
    r = run(args)
    assert "already stored" in r.stderr
    after = rows(db, "r")
    assert len(after) == 4
    assert sorted(g[2] for g in after) == [0, 1, 2, 3]


def test_an_rgb_policy_gets_its_cameras_in_process_and_over_grpc(farm, tmp_path):
    # A toy rgb model (cameras + proprio, no object poses) made from one demo recorded with images.
    flare = farm["flare"]
    data, model = str(tmp_path / "rgb.hdf5"), tmp_path / "rgb"
    run([flare, "demos", "--task", TASK, "--n", "1", "--images", "--workers", "1", "--out", data])
    run([flare, "train", "--data", data, "--out", str(model), "--obs_mode", "rgb", "--image_size", "84", "--steps",
         "2", "--batch", "4", "--hidden", "16"])
    run([flare, "train", "--data", data, "--out", str(model / "adapters" / f"{TASK}_retry"), "--backbone", str(model),
         "--adapter", f"{TASK}_retry", "--rank", "2", "--steps", "2", "--batch", "4"])
    common = ["eval", "--tasks", TASK, "--methods", "retry", "--trials", "1", "--horizon", "5", "--videos", "0"]
    # In-process: the farm renders the model's cameras into every observation.
    run([flare, *common, "--models", str(model), "--out", str(tmp_path / "local"), "--id", "rgb"])
    # Over gRPC: the sim sessions are created with images at the size GetPolicyInfo names.
    port = free_port()
    proc = subprocess.Popen([os.path.join(farm["bin"], "flare-policy"), f"--port={port}", "--metrics_port=0",
                             "--host=127.0.0.1", f"--model={model}"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        grpc.channel_ready_future(grpc.insecure_channel(f"127.0.0.1:{port}")).result(timeout=60)
        run([flare, *common, "--sim", farm["remote"][1], "--policy", f"127.0.0.1:{port}", "--out",
             str(tmp_path / "remote"), "--id", "rgb"])
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    for where in ("local", "remote"):
        (g,) = rows(tmp_path / where / "results.sqlite", "rgb")
        assert g[4] in ("success", "failure"), (where, g)  # an episode that never got its images is an error


def test_an_unreachable_service_is_named(farm):
    port = free_port()
    r = run([farm["flare"], "eval", "--tasks", TASK, "--methods", "retry", "--trials", "1", "--sim",
             f"127.0.0.1:{port}", "--policy", f"127.0.0.1:{farm['ports']['policy']}", "--out",
             str(farm["dir"] / "x")], ok=False)
    assert r.returncode != 0
    assert f"127.0.0.1:{port}" in r.stderr and "unreachable" in r.stderr


@pytest.mark.parametrize("flags,message", [
    (["--methods", "magic"], "unknown method 'magic'"),
    (["--trials", "0"], "--trials must be >= 1"),
    (["--tasks", "no_such_task"], "unknown task 'no_such_task'"),
    (["--methods", "flare", "--sim", "x"], "needs an MLLM arbiter"),
    (["--stall-kick", "30:0.9"], "distance_m 0.9 is outside (0, 0.5]"),
])
def test_an_invalid_spec_is_rejected_before_anything_runs(farm, flags, message):
    base = {"--tasks": TASK, "--methods": "retry", "--trials": "1"}
    it = iter(flags)
    for k in it:
        base[k] = next(it)
    args = [farm["flare"], "eval", "--out", str(farm["dir"] / "bad")]
    for k, v in base.items():
        if k != "--sim":
            args += [k, v]
    r = run(args, ok=False)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr


def test_the_orchestrator_binary_runs_an_evaluation_over_its_rpc(farm, tmp_path):
    gen = tmp_path / "gen"
    gen.mkdir()
    protos = [os.path.join("flare", "v1", f) for f in ("common.proto", "sim.proto", "arbiter.proto", "orchestrator.proto")]
    subprocess.run(["protoc", "-I", os.path.join(ROOT, "proto"), f"--python_out={gen}", f"--grpc_out={gen}",
                    "--plugin=protoc-gen-grpc=/usr/bin/grpc_python_plugin", *protos], check=True)
    sys.path.insert(0, str(gen))
    from flare.v1 import orchestrator_pb2, orchestrator_pb2_grpc

    port, metrics_port = free_port(), free_port()
    remote = farm["remote"]
    proc = subprocess.Popen([os.path.join(farm["bin"], "flare-orchestrator"), f"--port={port}",
                             f"--metrics_port={metrics_port}", "--host=127.0.0.1", f"--sim={remote[1]}",
                             f"--policy={remote[3]}", f"--arbiter={remote[5]}", f"--out_dir={tmp_path / 'orch'}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        channel = grpc.insecure_channel(f"127.0.0.1:{port}")
        grpc.channel_ready_future(channel).result(timeout=60)
        stub = orchestrator_pb2_grpc.OrchestratorServiceStub(channel)
        req = orchestrator_pb2.RunEvaluationRequest(evaluation_id="rpc", task_ids=[TASK],
                                                    methods=[orchestrator_pb2.METHOD_RETRY], trials_per_task=2,
                                                    horizon_steps=15)
        progress = list(stub.RunEvaluation(req, timeout=300))
        assert progress[-1].finished
        assert progress[-1].episodes_done == 2
        assert progress[-1].rates[0].episodes == 2
        res = stub.GetResults(orchestrator_pb2.GetResultsRequest(evaluation_id="rpc"), timeout=30)
        assert len(res.episodes) == 2
        with pytest.raises(grpc.RpcError) as e:
            list(stub.RunEvaluation(orchestrator_pb2.RunEvaluationRequest(evaluation_id="bad", task_ids=[TASK],
                                                                          trials_per_task=1), timeout=30))
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        with pytest.raises(grpc.RpcError) as e:
            list(stub.RunEvaluation(orchestrator_pb2.RunEvaluationRequest(
                evaluation_id="bad", task_ids=[TASK], methods=[orchestrator_pb2.METHOD_RETRY], trials_per_task=1,
                stall_kick_still_steps=-1), timeout=30))
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "still_steps -1 is negative" in e.value.details()
        with pytest.raises(grpc.RpcError) as e:
            list(stub.RunEvaluation(orchestrator_pb2.RunEvaluationRequest(
                evaluation_id="bad", task_ids=["no_such_task"], methods=[orchestrator_pb2.METHOD_RETRY],
                trials_per_task=1), timeout=30))
        assert e.value.code() == grpc.StatusCode.NOT_FOUND
        with pytest.raises(grpc.RpcError) as e:
            stub.GetResults(orchestrator_pb2.GetResultsRequest(evaluation_id="never"), timeout=30)
        assert e.value.code() == grpc.StatusCode.NOT_FOUND
        body = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
        assert f'flare_orchestrator_episodes_total{{method="retry",outcome="failure",task="{TASK}"}}' in body or \
               f'flare_orchestrator_episodes_total{{method="retry",outcome="success",task="{TASK}"}}' in body
        assert "flare_orchestrator_latency_seconds_bucket" in body
        check = channel.unary_unary("/grpc.health.v1.Health/Check", request_serializer=lambda b: b,
                                    response_deserializer=lambda b: b)
        assert check(b"", timeout=10) == b"\x08\x01"
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
