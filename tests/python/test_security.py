"""A real flare-sim with a bearer token and TLS, reached by the Python client (flare_client) and by the
health probe (flare-health): typed errors carrying the server's message for a missing or wrong token,
TLS with a certificate made by openssl, and the start-up refusals that name the bad file."""
import os
import socket
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TOKEN = "s3cret-token"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def bin_dir():
    d = os.environ.get("FLARE_BIN")
    assert d, "FLARE_BIN is not set: run through ctest (cmake/security.cmake sets it)"
    return d


@pytest.fixture(scope="module")
def fc():
    path = os.path.join(ROOT, "clients", "python")
    if path not in sys.path:
        sys.path.insert(0, path)
    import flare_client
    return flare_client


def env():
    return {k: v for k, v in os.environ.items() if k != "FLARE_AUTH_TOKEN"}


def health(bin_dir, address, *flags, timeout_s=60):
    return subprocess.run([f"{bin_dir}/flare-health", "--addr", address, "--timeout_s", str(timeout_s), *flags],
                          capture_output=True, text=True, env=env())


@pytest.fixture
def token_file(tmp_path):
    p = tmp_path / "token"
    p.write_text(TOKEN + "\n")
    return str(p)


@pytest.fixture(scope="module")
def cert(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    key, crt = d / "sim.key", d / "sim.crt"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                    "-days", "1", "-subj", "/CN=flare", "-addext", "subjectAltName=DNS:flare,DNS:localhost,IP:127.0.0.1",
                    "-keyout", str(key), "-out", str(crt)], check=True, capture_output=True)
    return str(crt), str(key)


class Sim:
    """flare-sim on 127.0.0.1 with `flags`, healthy (checked with `health_flags`) before the test runs."""

    def __init__(self, bin_dir, flags, health_flags=()):
        self.address = f"127.0.0.1:{free_port()}"
        self.proc = subprocess.Popen([f"{bin_dir}/flare-sim", "--host=127.0.0.1", f"--port={self.address.split(':')[1]}",
                                      "--metrics_port=0", *flags], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, env=env())
        h = health(bin_dir, self.address, *health_flags)
        if h.returncode != 0:
            self.stop()
            raise AssertionError(f"flare-sim did not become healthy: {h.stderr}\n{self.proc.stdout.read()}")

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def episode(fc, sim, **farm_options):
    """A stack_d0 session on `sim` through Farm.episode. With an adapter named, the episode opens a
    policy channel but calls only the simulator before its first step: the sim's address stands in."""
    farm = fc.Farm(sim=sim.address, policy=sim.address, **farm_options)
    return farm.episode("stack_d0", adapter="base", camera=None)


def test_a_missing_or_wrong_token_raises_unauthenticated_with_the_servers_message(bin_dir, fc, token_file):
    sim = Sim(bin_dir, [f"--auth_token_file={token_file}"])  # health answered without a token
    try:
        with pytest.raises(fc.errors.Unauthenticated) as e:
            episode(fc, sim, token="not-the-token", timeout_s=20)
        assert e.value.details == "flare-sim: call /flare.v1.SimService/CreateSession has a wrong bearer token"
        assert e.value.method == f"sim.CreateSession ({sim.address})"
        with pytest.raises(fc.errors.Unauthenticated) as e:
            episode(fc, sim, timeout_s=20)
        assert "carries no 'authorization: Bearer <token>' metadata" in e.value.details
        with episode(fc, sim, token=TOKEN, timeout_s=60) as ep:
            assert ep.session_id and ep.info.task_id == "stack_d0"
    finally:
        sim.stop()


def test_tls_with_the_token_and_plaintext_refused(bin_dir, fc, cert, token_file):
    crt, key = cert
    sim = Sim(bin_dir, [f"--tls_cert={crt}", f"--tls_key={key}", f"--auth_token_file={token_file}"],
              health_flags=["--tls_ca", crt])
    try:
        # The certificate names flare, localhost and 127.0.0.1; another name fails the handshake.
        assert health(bin_dir, sim.address, "--tls_ca", crt, "--tls_server_name", "flare").returncode == 0
        bad = health(bin_dir, sim.address, "--tls_ca", crt, "--tls_server_name", "elsewhere", timeout_s=3)
        assert bad.returncode == 1 and "TLS handshake" in bad.stderr, bad.stderr
        plain = health(bin_dir, sim.address, timeout_s=3)
        assert plain.returncode == 1, plain.stdout
        with open(crt, "rb") as f:
            roots = f.read()
        with episode(fc, sim, token=TOKEN, tls_roots=roots, tls_server_name="flare", timeout_s=60) as ep:
            assert ep.session_id
        with pytest.raises(fc.errors.Unauthenticated):
            episode(fc, sim, token="wrong", tls_roots=roots, timeout_s=20)
        with pytest.raises(fc.errors.Unavailable):
            episode(fc, sim, token=TOKEN, timeout_s=5)  # plaintext against the TLS port
    finally:
        sim.stop()


@pytest.mark.parametrize("flags,message", [
    (["--tls_cert={d}/missing.crt", "--tls_key={d}/missing.key"], "--tls_cert file {d}/missing.crt cannot be read"),
    (["--tls_cert={crt}"], "give both or neither (got only --tls_cert)"),
    (["--auth_token_file={d}/empty"], "--auth_token_file file {d}/empty holds no token"),
    (["--auth_token_file={d}/token", "--host=0.0.0.0"], "a bearer token without TLS needs a loopback --host"),
])
def test_the_server_refuses_to_start_naming_what_is_wrong(bin_dir, cert, tmp_path, flags, message):
    (tmp_path / "empty").write_text("\n")
    (tmp_path / "token").write_text(TOKEN)
    fill = dict(d=str(tmp_path), crt=cert[0])
    r = subprocess.run([f"{bin_dir}/flare-sim", "--host=127.0.0.1", f"--port={free_port()}", "--metrics_port=0",
                        *[f.format(**fill) for f in flags]], capture_output=True, text=True, timeout=60, env=env())
    assert r.returncode == 1, r.stderr
    assert message.format(**fill) in r.stderr, r.stderr


def test_a_secured_farm_runs_evaluations(bin_dir, fc, cert, token_file, tmp_path):
    """sim (mTLS), policy and arbiter (TLS) with the token; flare-orchestrator reaches them with
    --tls_ca, its own certificate and the token, and runs its start-up evaluation through its own TLS
    port; `flare eval` does the same from the command line, and fails naming the refusal without the
    token."""
    crt, key = cert
    flare = f"{bin_dir}/flare"
    data, model = str(tmp_path / "sample.hdf5"), tmp_path / "model"
    subprocess.run([f"{bin_dir}/flare_write_sample_dataset", data, "4"], check=True, capture_output=True)
    subprocess.run([flare, "train", "--data", data, "--out", str(model), "--steps", "5", "--batch", "16",
                    "--hidden", "32", "--eval_every", "5"], check=True, capture_output=True)
    subprocess.run([flare, "train", "--data", data, "--out", str(model / "adapters" / "coffee_d0_retry"),
                    "--backbone", str(model), "--adapter", "coffee_d0_retry", "--rank", "2", "--steps", "3",
                    "--batch", "16"], check=True, capture_output=True)
    tls = [f"--tls_cert={crt}", f"--tls_key={key}", f"--auth_token_file={token_file}"]
    probe = ["--tls_ca", crt, "--tls_server_name", "flare", "--tls_cert", crt, "--tls_key", key]
    procs, addr = [], {}
    try:
        for name, binary, flags in [("sim", "flare-sim", tls + [f"--tls_client_ca={crt}"]),
                                    ("policy", "flare-policy", tls + [f"--model={model}"]),
                                    ("arbiter", "flare-arbiter", tls)]:
            port = free_port()
            addr[name] = f"127.0.0.1:{port}"
            procs.append(subprocess.Popen([f"{bin_dir}/{binary}", "--host=127.0.0.1", f"--port={port}",
                                           "--metrics_port=0", *flags], stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, env=env()))
            assert health(bin_dir, addr[name], *probe).returncode == 0, name
        remote = [f"--sim={addr['sim']}", f"--policy={addr['policy']}", f"--arbiter={addr['arbiter']}"]

        port = free_port()
        procs.append(subprocess.Popen([f"{bin_dir}/flare-orchestrator", "--host=127.0.0.1", f"--port={port}",
                                       "--metrics_port=0", *tls, f"--tls_ca={crt}", "--tls_server_name=flare",
                                       *remote, f"--out_dir={tmp_path / 'orch'}", "--eval_tasks=coffee_d0",
                                       "--eval_methods=retry", "--eval_trials=1", "--eval_horizon=5",
                                       "--eval_id=secured"], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, env=env()))
        orch = f"127.0.0.1:{port}"
        assert health(bin_dir, orch, "--tls_ca", crt).returncode == 0
        with open(crt, "rb") as f:
            farm = fc.Farm(orchestrator=orch, token=TOKEN, tls_roots=f.read(), timeout_s=30)
        rows = []
        for _ in range(240):  # the start-up evaluation: one episode of 5 steps
            try:
                rows = farm.results("secured")
            except fc.errors.NotFound:
                pass
            if rows:
                break
            time.sleep(0.5)
        assert [(r["task"], r["method"]) for r in rows] == [("coffee_d0", "retry")], rows
        assert rows[0]["outcome"] in ("success", "failure"), rows

        # The terminal client, as the evaluation Job runs it.
        client = [sys.executable, "-m", "flare_client", "results", "--orchestrator", orch, "--id", "secured",
                  "--tls_ca", crt]
        cenv = dict(env(), PYTHONPATH=os.path.join(ROOT, "clients", "python"))
        r = subprocess.run(client + ["--auth_token_file", token_file], capture_output=True, text=True, env=cenv)
        assert r.returncode == 0 and r.stdout.count("\n") == 2, r.stderr  # header and one row
        r = subprocess.run(client, capture_output=True, text=True, env=cenv)
        assert r.returncode == 1 and "UNAUTHENTICATED" in r.stderr, r.stderr

        cli_security = [f"--tls_ca={crt}", "--tls_server_name=flare", f"--tls_cert={crt}", f"--tls_key={key}"]
        ev = [flare, "eval", "--tasks", "coffee_d0", "--methods", "retry", "--trials", "1", "--horizon", "5",
              "--videos", "0", "--out", str(tmp_path / "eval"), *remote, *cli_security]
        r = subprocess.run(ev + [f"--auth_token_file={token_file}"], capture_output=True, text=True, timeout=300,
                           env=env())
        assert r.returncode == 0, r.stderr
        r = subprocess.run(ev + ["--id", "no-token"], capture_output=True, text=True, timeout=300, env=env())
        assert r.returncode == 1, r.stderr
        assert f"flare-policy at {addr['policy']}: flare-policy: call /flare.v1.PolicyService/ListAdapters carries no" \
            in r.stderr, r.stderr
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
