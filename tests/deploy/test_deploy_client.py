"""The Python client (clients/python/flare_client) against the live local services, and the example
notebook executed with `jupyter nbconvert --execute`, so that neither can rot."""
import json
import os
import socket
import subprocess

import numpy as np
import pytest

from conftest import ROOT, TASK, free_port, run


def test_run_evaluation_streams_progress_until_finished(evaluated_farm):
    p = evaluated_farm.topple_progress
    # One message per finished episode, then the closing one.
    assert [(x.episodes_done, x.finished) for x in p] == [(1, False), (1, True)]
    assert p[0].latest is not None
    assert p[-1].finished and p[-1].episodes_total == 1
    assert p[-1].rates[0].task == TASK and p[-1].rates[0].method == "oracle" and p[-1].rates[0].episodes == 1
    assert p[0].latest["resets"] >= 1  # the toppled pod was reset


def test_results_are_plain_rows(evaluated_farm, client_module):
    rows = evaluated_farm.client.results(evaluated_farm.eval_id)
    assert len(rows) == evaluated_farm.eval_size
    r = rows[0]
    assert set(r) == {"evaluation_id", "task", "method", "trial", "seed", "outcome", "steps", "resets",
                      "wall_time_s", "video_path", "error_message"}
    assert r["evaluation_id"] == evaluated_farm.eval_id and r["task"] == "stack_d0"
    json.dumps(rows)  # plain values only
    only = evaluated_farm.client.results(evaluated_farm.eval_id, method="retry")
    assert only and {x["method"] for x in only} == {"retry"}
    rates = evaluated_farm.client.success_rates(evaluated_farm.eval_id)
    assert {(x.task, x.method) for x in rates} == {("stack_d0", m) for m in ("base", "retry")}
    assert all(x.episodes == 2 and 0 <= x.success_rate <= 1 for x in rates)


def test_an_episode_runs_step_by_step_with_frames_as_arrays(evaluated_farm):
    c = evaluated_farm.client
    with c.episode(TASK, seed=7, image_px=64) as ep:
        assert ep.adapter == f"{TASK}_retry"
        steps = list(ep.steps(max_steps=6))
        session = ep.session_id
    assert [s.step for s in steps] == list(range(7))
    for s in steps:
        assert isinstance(s.frame, np.ndarray) and s.frame.shape == (64, 64, 3) and s.frame.dtype == np.uint8
        assert s.low_dim["robot0_eef_pos"].shape == (3,)
    assert all(len(s.action) == 7 and all(-1 <= a <= 1 for a in s.action) for s in steps[1:])
    assert steps[0].frame.std() > 0  # a rendered scene, not a blank buffer
    # The session was closed on leaving the block.
    from flare.v1 import sim_pb2
    with pytest.raises(Exception) as e:
        c._service("sim").call("Reset", sim_pb2.ResetRequest(session_id=session))
    assert type(e.value).__name__ == "NotFound"


def test_adapters_are_listed_and_loaded(evaluated_farm, client_module, tiny_model):
    c = evaluated_farm.client
    ids = [a["adapter_id"] for a in c.list_adapters()]
    assert ids == sorted([f"{TASK}_base", f"{TASK}_reset_coffee_pod", f"{TASK}_retry", "stack_d0",
                          "stack_d0_noperturb"])
    a = c.load_adapter("coffee_d0_retry_copy", str(tiny_model / "adapters" / f"{TASK}_retry"))
    assert a["adapter_id"] == "coffee_d0_retry_copy" and a["rank"] == 2
    assert "coffee_d0_retry_copy" in [x["adapter_id"] for x in c.list_adapters()]
    with pytest.raises(client_module.errors.AlreadyExists):
        c.load_adapter("coffee_d0_retry_copy", str(tiny_model / "adapters" / f"{TASK}_retry"))
    c.load_adapter("coffee_d0_retry_copy", str(tiny_model / "adapters" / f"{TASK}_base"), replace=True)


def test_errors_are_typed_and_carry_the_server_message(evaluated_farm, client_module):
    fc, c = client_module, evaluated_farm.client
    with pytest.raises(fc.errors.NotFound) as e:
        c.results("no-such-evaluation")
    assert "no-such-evaluation" in e.value.details and e.value.method.startswith("orchestrator.GetResults")
    with pytest.raises(fc.errors.InvalidArgument):
        list(c.run_evaluation("bad", tasks=[TASK], methods=["retry"], trials=0))
    with pytest.raises(fc.errors.NotFound) as e:
        list(c.run_evaluation("bad2", tasks=["no_such_task"], methods=["retry"], trials=1))
    assert "unknown task 'no_such_task'" in e.value.details
    with pytest.raises(fc.errors.InvalidArgument) as e:
        list(c.run_evaluation("bad4", tasks=[TASK], methods=["retry"], trials=1, stall_kick_steps=30, stall_kick_m=0.9))
    assert "distance_m 0.9 is outside (0, 0.5]" in e.value.details
    with pytest.raises(ValueError, match="unknown method 'magic'"):
        list(c.run_evaluation("bad3", tasks=[TASK], methods=["magic"], trials=1))
    dead = fc.Farm(orchestrator=f"127.0.0.1:{free_port()}", timeout_s=2)
    with pytest.raises(fc.errors.Unavailable):
        dead.results("x")
    # A peer that accepts the connection and never answers: the deadline always passes first (a tiny
    # deadline on the live orchestrator is rounded up to a millisecond by gRPC, which a fast answer beats).
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        with pytest.raises(fc.errors.DeadlineExceeded):
            fc.Farm(orchestrator=f"127.0.0.1:{silent.getsockname()[1]}", timeout_s=1).results("x")
    with pytest.raises(ValueError, match="no address for policy"):
        fc.Farm(orchestrator="x:1").list_adapters()


def test_the_example_notebook_runs(evaluated_farm, tmp_path):
    nb = os.path.join(ROOT, "clients", "python", "examples", "evaluate.ipynb")
    env = dict(os.environ, FLARE_ORCHESTRATOR=evaluated_farm.grpc["orchestrator"][0],
               # The other replica: flare-sim crashes creating a second OSMesa renderer in one process
               # (core/sim/renderer.cc, reported in docs/deployment.md), and the test above rendered on [0].
               FLARE_SIM=evaluated_farm.grpc["sim"][1], FLARE_POLICY=evaluated_farm.grpc["policy"][0],
               FLARE_NOTEBOOK_TRIALS="1", FLARE_NOTEBOOK_HORIZON="15", FLARE_NOTEBOOK_EVAL_ID="notebook",
               PYTHONPATH=os.path.join(ROOT, "clients", "python"))
    out = tmp_path / "evaluate.out.ipynb"
    evaluated_farm.evaluations.append("notebook")
    run(["jupyter", "nbconvert", "--to", "notebook", "--execute", "--ExecutePreprocessor.timeout=240",
         "--output", str(out), nb], env=env, timeout=300)
    cells = json.load(open(out))["cells"]
    outputs = [o for cell in cells if cell["cell_type"] == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o["output_type"] == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "the notebook drew no plot"
    text = "".join("".join(o.get("text", "")) for o in outputs)
    assert "episodes done: 2 / 2" in text, text


def test_the_command_line_resumes_a_finished_evaluation_and_prints_rows(evaluated_farm):
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "clients", "python"))
    f = evaluated_farm.orch_flags
    base = ["/usr/bin/python3", "-m", "flare_client"]
    r = run(base + ["eval", "--orchestrator", evaluated_farm.grpc["orchestrator"][0], "--id", f["eval_id"],
                    "--tasks", f["eval_tasks"], "--methods", f["eval_methods"], "--trials", f["eval_trials"],
                    "--horizon", f["eval_horizon"]], env=env)
    assert f"finished: {evaluated_farm.eval_size} / {evaluated_farm.eval_size} episodes" in r.stdout
    r = run(base + ["results", "--orchestrator", evaluated_farm.grpc["orchestrator"][0], "--id", f["eval_id"]],
            env=env)
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("evaluation_id,task,method,trial") and len(lines) == 1 + evaluated_farm.eval_size
    r = run(base + ["results", "--orchestrator", evaluated_farm.grpc["orchestrator"][0], "--id", "never"], ok=False,
            env=env)
    assert r.returncode == 2 and "NOT_FOUND" in r.stderr and "never" in r.stderr
