"""The client's bearer token and TLS options against a real gRPC server (Python's, in this process)
that checks the token and serves over TLS with a certificate made by openssl: this pins the client's
side alone. The flare services' own check is tested in tests/python/test_security.py."""
import subprocess
from concurrent import futures

import grpc
import pytest

from conftest import free_port


@pytest.fixture(scope="module")
def pb(client_module):
    from flare.v1 import orchestrator_pb2, orchestrator_pb2_grpc
    return orchestrator_pb2, orchestrator_pb2_grpc


def serve(pb, credentials=None):
    orchestrator_pb2, orchestrator_pb2_grpc = pb

    class Orchestrator(orchestrator_pb2_grpc.OrchestratorServiceServicer):
        def GetResults(self, request, context):
            md = dict(context.invocation_metadata())
            if md.get("authorization") != "Bearer s3cret":
                context.abort(grpc.StatusCode.UNAUTHENTICATED, "missing or wrong bearer token")
            return orchestrator_pb2.GetResultsResponse(rates=[orchestrator_pb2.SuccessRate(
                task_id="stack_d0", method=orchestrator_pb2.METHOD_RETRY, episodes=4, successes=3,
                success_rate=0.75)])

    server = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    orchestrator_pb2_grpc.add_OrchestratorServiceServicer_to_server(Orchestrator(), server)
    port = free_port()
    if credentials is None:
        server.add_insecure_port(f"127.0.0.1:{port}")
    else:
        server.add_secure_port(f"localhost:{port}", credentials)
    server.start()
    return server, port


def test_the_bearer_token_is_sent_on_every_call(pb, client_module):
    fc = client_module
    server, port = serve(pb)
    try:
        (rate,) = fc.Farm(orchestrator=f"127.0.0.1:{port}", token="s3cret").success_rates("e")
        assert (rate.task, rate.method, rate.successes, rate.episodes) == ("stack_d0", "retry", 3, 4)
        with pytest.raises(fc.errors.Unauthenticated) as e:
            fc.Farm(orchestrator=f"127.0.0.1:{port}", token="wrong").success_rates("e")
        assert e.value.details == "missing or wrong bearer token"
        with pytest.raises(fc.errors.Unauthenticated):
            fc.Farm(orchestrator=f"127.0.0.1:{port}").success_rates("e")
    finally:
        server.stop(0)


def test_tls_with_a_given_root_certificate(pb, client_module, tmp_path):
    fc = client_module
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
                    "-addext", "subjectAltName=DNS:localhost", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True)
    creds = grpc.ssl_server_credentials([(key.read_bytes(), cert.read_bytes())])
    server, port = serve(pb, creds)
    try:
        farm = fc.Farm(orchestrator=f"localhost:{port}", token="s3cret", tls_roots=cert.read_bytes(), timeout_s=10)
        assert farm.success_rates("e")[0].success_rate == 0.75
        # Plaintext against the TLS port fails, as does TLS trusting only the system's roots.
        with pytest.raises(fc.errors.Unavailable):
            fc.Farm(orchestrator=f"localhost:{port}", token="s3cret", timeout_s=5).success_rates("e")
        with pytest.raises(fc.errors.Unavailable):
            fc.Farm(orchestrator=f"localhost:{port}", token="s3cret", tls=True, timeout_s=5).success_rates("e")
    finally:
        server.stop(0)
