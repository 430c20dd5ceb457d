"""The flare-sim binary as a user runs it: health service, server reflection, /metrics, and a
clean shutdown on SIGTERM. Raw gRPC calls with hand-encoded protobuf bytes keep this test free
of generated stubs."""
import os
import signal
import socket
import subprocess
import time
import urllib.request

import grpc
import pytest


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    bin_dir = os.environ.get("FLARE_BIN")
    if not bin_dir:
        pytest.skip("FLARE_BIN is not set (ctest sets it)")
    port, metrics_port = free_port(), free_port()
    proc = subprocess.Popen([os.path.join(bin_dir, "flare-sim"), f"--port={port}", f"--metrics_port={metrics_port}",
                             "--host=127.0.0.1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    grpc.channel_ready_future(channel).result(timeout=60)
    yield proc, channel, metrics_port
    if proc.poll() is None:
        proc.kill()


def test_health_reports_serving(server):
    _, channel, _ = server
    check = channel.unary_unary("/grpc.health.v1.Health/Check", request_serializer=lambda b: b,
                                response_deserializer=lambda b: b)
    # HealthCheckRequest{service: ""} is empty; HealthCheckResponse{status: SERVING} is 08 01.
    assert check(b"", timeout=10) == b"\x08\x01"


def test_reflection_lists_the_sim_service(server):
    _, channel, _ = server
    info = channel.stream_stream("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                                 request_serializer=lambda b: b, response_deserializer=lambda b: b)
    # ServerReflectionRequest{list_services: "*"}: field 7, length-delimited.
    replies = list(info(iter([b"\x3a\x01*"]), timeout=10))
    assert any(b"flare.v1.SimService" in r for r in replies)


def test_metrics_endpoint_serves_sim_metrics(server):
    _, _, metrics_port = server
    body = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    assert "flare_sim_active_sessions" in body
    assert 'flare_sim_steps_total{task="stack_d0"}' in body


def test_sigterm_shuts_down_cleanly(server):
    proc, _, _ = server
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
