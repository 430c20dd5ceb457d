"""The flare-arbiter binary as a user runs it: health service, server reflection, /metrics, exact
status codes for an unknown backend and an unreachable model API, the API key never printed, and a
clean shutdown on SIGTERM. Raw gRPC calls with hand-encoded protobuf bytes keep this test free of
generated stubs."""
import os
import signal
import socket
import subprocess
import urllib.request

import grpc
import pytest

SECRET = "sk-never-print-me-4242"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def varint(n):
    out = b""
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out += bytes([b | 0x80])
        else:
            return out + bytes([b])


def field(number, payload):  # a length-delimited field
    return varint(number << 3 | 2) + varint(len(payload)) + payload


def analyze_request(backend, task="coffee_d0"):
    image = field(1, b"agentview_image") + field(2, b"\x08\x01\x10\x01" + field(3, b"\x10\x20\x30"))
    frame = b"\x08\x00" + field(3, image)  # step 0, one 1x1 image
    return field(1, field(1, task.encode())) + field(2, frame) + field(3, backend.encode())


@pytest.fixture(scope="module")
def server():
    bin_dir = os.environ.get("FLARE_BIN")
    if not bin_dir:
        pytest.skip("FLARE_BIN is not set (ctest sets it)")
    port, metrics_port = free_port(), free_port()
    env = dict(os.environ, FLARE_TEST_ARBITER_KEY=SECRET)
    proc = subprocess.Popen([os.path.join(bin_dir, "flare-arbiter"), f"--port={port}", f"--metrics_port={metrics_port}",
                             "--host=127.0.0.1", "--backends=oracle,openai", "--openai_base_url=http://127.0.0.1:1/v1",
                             "--openai_api_key_env=FLARE_TEST_ARBITER_KEY", "--http_max_attempts=2"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    grpc.channel_ready_future(channel).result(timeout=60)
    yield proc, channel, metrics_port
    if proc.poll() is None:
        proc.kill()


def call_analyze(channel, request):
    analyze = channel.unary_unary("/flare.v1.ArbiterService/AnalyzeEpisode", request_serializer=lambda b: b,
                                  response_deserializer=lambda b: b)
    return analyze(request, timeout=30)


def test_health_reports_serving(server):
    _, channel, _ = server
    check = channel.unary_unary("/grpc.health.v1.Health/Check", request_serializer=lambda b: b,
                                response_deserializer=lambda b: b)
    assert check(b"", timeout=10) == b"\x08\x01"


def test_reflection_lists_the_arbiter_service(server):
    _, channel, _ = server
    info = channel.stream_stream("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                                 request_serializer=lambda b: b, response_deserializer=lambda b: b)
    replies = list(info(iter([b"\x3a\x01*"]), timeout=10))
    assert any(b"flare.v1.ArbiterService" in r for r in replies)


def test_unknown_backend_is_not_found(server):
    _, channel, _ = server
    with pytest.raises(grpc.RpcError) as e:
        call_analyze(channel, analyze_request("nope"))
    assert e.value.code() == grpc.StatusCode.NOT_FOUND
    assert 'backend "nope" is not served here' in e.value.details()


def test_unreachable_model_api_is_unavailable(server):
    _, channel, _ = server
    with pytest.raises(grpc.RpcError) as e:
        call_analyze(channel, analyze_request("openai"))
    assert e.value.code() == grpc.StatusCode.UNAVAILABLE
    assert SECRET not in e.value.details()


def test_metrics_count_requests_by_backend_and_outcome(server):
    _, _, metrics_port = server
    body = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    assert 'flare_arbiter_requests_total{backend="openai",method="analyze",outcome="unavailable"} 1' in body
    assert "flare_arbiter_monitor_streams 0" in body


def test_sigterm_shuts_down_cleanly_and_never_printed_the_key(server):
    proc, _, _ = server
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
    output = proc.stdout.read().decode()
    assert "serving gRPC" in output
    assert SECRET not in output
