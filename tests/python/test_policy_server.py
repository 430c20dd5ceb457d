"""The flare-policy binary as a user runs it, on a small model that `flare train` makes from a
synthetic dataset: health service, server reflection, an Infer call with hand-encoded protobuf bytes,
/metrics, and a clean shutdown on SIGTERM. Also checks the CLI's train -> adapter -> rollout path."""
import os
import signal
import socket
import struct
import subprocess
import urllib.request

import grpc
import pytest


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(args):
    out = subprocess.run(args, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    bin_dir = os.environ.get("FLARE_BIN")
    if not bin_dir:
        pytest.skip("FLARE_BIN is not set (ctest sets it)")
    d = tmp_path_factory.mktemp("policy")
    data = str(d / "sample.hdf5")
    run([os.path.join(bin_dir, "flare_write_sample_dataset"), data, "4"])
    flare = os.path.join(bin_dir, "flare")
    common = ["--steps", "20", "--batch", "16", "--hidden", "32", "--eval_every", "10"]
    run([flare, "train", "--data", data, "--out", str(d / "model")] + common)
    run([flare, "train", "--data", data, "--out", str(d / "model" / "adapters" / "coffee_d0"), "--backbone",
         str(d / "model"), "--adapter", "coffee_d0", "--rank", "2", "--steps", "10", "--batch", "16"])
    return bin_dir, d / "model"


def test_train_writes_the_model_and_a_peft_adapter(model):
    _, m = model
    assert (m / "policy_config.json").exists() and (m / "model.safetensors").exists()
    assert (m / "adapters" / "coffee_d0" / "adapter_config.json").exists()
    assert (m / "adapters" / "coffee_d0" / "adapter_model.safetensors").exists()


def test_rollout_prints_a_wilson_interval(model):
    bin_dir, m = model
    out = run([os.path.join(bin_dir, "flare"), "rollout", "--task", "coffee_d0", "--model", str(m),
               "--adapter", "coffee_d0", "--n", "1"])
    assert "Wilson 95%" in out and "successes" in out


@pytest.fixture(scope="module")
def server(model):
    bin_dir, m = model
    port, metrics_port = free_port(), free_port()
    proc = subprocess.Popen([os.path.join(bin_dir, "flare-policy"), f"--port={port}", f"--metrics_port={metrics_port}",
                             "--host=127.0.0.1", f"--model={m}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    grpc.channel_ready_future(channel).result(timeout=60)
    yield proc, channel, metrics_port
    if proc.poll() is None:
        proc.kill()


def test_health_reports_serving(server):
    _, channel, _ = server
    check = channel.unary_unary("/grpc.health.v1.Health/Check", request_serializer=lambda b: b,
                                response_deserializer=lambda b: b)
    assert check(b"", timeout=10) == b"\x08\x01"


def test_reflection_lists_the_policy_service(server):
    _, channel, _ = server
    info = channel.stream_stream("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                                 request_serializer=lambda b: b, response_deserializer=lambda b: b)
    replies = list(info(iter([b"\x3a\x01*"]), timeout=10))
    assert any(b"flare.v1.PolicyService" in r for r in replies)


def _field(num, payload):
    """A length-delimited protobuf field."""
    key = (num << 3) | 2
    n = len(payload)
    varint = b""
    while True:
        b = n & 0x7F
        n >>= 7
        varint += bytes([b | (0x80 if n else 0)])
        if not n:
            break
    return bytes([key]) + varint + payload


def _low_dim_entry(key, values):
    float_list = _field(1, struct.pack(f"<{len(values)}d", *values))  # packed repeated double
    return _field(3, _field(1, key.encode()) + _field(2, float_list))  # map<string, FloatList> entry


def test_infer_answers_and_unknown_adapter_is_not_found(server):
    _, channel, _ = server
    infer = channel.unary_unary("/flare.v1.PolicyService/Infer", request_serializer=lambda b: b,
                                response_deserializer=lambda b: b)
    obs = (_low_dim_entry("robot0_eef_pos", [0.0, 0.0, 1.0]) + _low_dim_entry("robot0_eef_quat", [1, 0, 0, 0]) +
           _low_dim_entry("robot0_gripper_qpos", [0.02, -0.02]) + _low_dim_entry("object", [0.1] * 14))
    reply = infer(_field(1, b"coffee_d0") + _field(2, obs), timeout=10)
    assert reply.startswith(_field(1, b"coffee_d0"))
    with pytest.raises(grpc.RpcError) as e:
        infer(_field(1, b"nope") + _field(2, obs), timeout=10)
    assert e.value.code() == grpc.StatusCode.NOT_FOUND


def test_metrics_endpoint_serves_policy_metrics(server):
    _, _, metrics_port = server
    body = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    assert "flare_policy_adapters_loaded 1" in body
    assert 'flare_policy_inference_seconds_count{adapter="coffee_d0"}' in body


def test_sigterm_shuts_down_cleanly(server):
    proc, _, _ = server
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
