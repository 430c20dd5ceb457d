"""docker-compose.yml and deploy/docker/Dockerfile without a Docker engine: the file is valid for
Debian's docker-compose, every image's entrypoint is a binary the build produces (and the runtime
stages carry the libraries those binaries link), the health probe works, the replica wrapper works."""
import functools
import os
import re
import subprocess

import pytest

from conftest import ROOT, run, free_port

FLARE_SERVICES = ("sim", "policy", "arbiter", "orchestrator")


def dockerfile_stages():
    """{stage: {"from": base, "entrypoint": [...], "copies": [(src, dst, from_stage)], "apt": [packages]}}"""
    stages, cur = {}, None
    text = open(os.path.join(ROOT, "deploy", "docker", "Dockerfile")).read().replace("\\\n", " ")
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        word, _, rest = line.partition(" ")
        word = word.upper()
        if word == "FROM":
            m = re.match(r"(\S+)(?:\s+AS\s+(\S+))?$", rest, re.I)
            assert m, line
            base, cur = m.group(1), m.group(2) or m.group(1)
            parent = stages.get(base, {"copies": [], "apt": [], "entrypoint": None})
            stages[cur] = {"from": base, "copies": list(parent["copies"]), "apt": list(parent["apt"]),
                           "entrypoint": parent["entrypoint"]}
        elif word == "COPY":
            parts = rest.split()
            frm = next((p.split("=", 1)[1] for p in parts if p.startswith("--from=")), None)
            paths = [p for p in parts if not p.startswith("--")]
            for src in paths[:-1]:
                stages[cur]["copies"].append((src, paths[-1], frm))
        elif word == "RUN" and "apt-get install" in rest:
            pkgs = rest.split("apt-get install", 1)[1].split("&&")[0].split()
            stages[cur]["apt"] += [p for p in pkgs if not p.startswith("-")]
        elif word == "ENTRYPOINT":
            import json
            stages[cur]["entrypoint"] = json.loads(rest)
    return stages


def test_compose_file_is_valid_for_docker_compose():
    r = run(["docker-compose", "-f", os.path.join(ROOT, "docker-compose.yml"), "config", "-q"], cwd=ROOT)
    assert r.stderr == ""


def test_compose_has_the_farm_with_health_checks_restarts_and_volumes(compose):
    s = compose["services"]
    assert set(s) == {"sim", "policy", "arbiter", "orchestrator", "prometheus", "grafana"}
    for name in FLARE_SERVICES:
        hc = s[name]["healthcheck"]["test"]
        assert hc[:3] == ["CMD", "/usr/local/bin/flare-health", "--addr"], hc
        port = next(a.split("=")[1] for a in s[name]["command"] if a.startswith("--port="))
        assert hc[-1] == f"127.0.0.1:{port}", f"{name} health check probes {hc[-1]}, serves {port}"
    for name in s:
        assert s[name]["restart"] == "unless-stopped", name
    # sim is scalable: no fixed container name and no host port.
    assert "container_name" not in s["sim"] and "ports" not in s["sim"]
    assert {v.split(":")[1] for v in s["policy"]["volumes"]} == {"/models"}
    assert {v.split(":")[1] for v in s["orchestrator"]["volumes"]} == {"/results", "/datasets"}
    for dep in ("sim", "policy", "arbiter"):
        assert s["orchestrator"]["depends_on"][dep]["condition"] == "service_healthy"
    assert "--eval_tasks=stack_d0" in s["orchestrator"]["command"]  # the shipped model's task adapters
    assert "--eval_methods=base,retry" in s["orchestrator"]["command"]
    assert "--backends=oracle" in s["arbiter"]["command"]
    g = {v.split(":")[1] for v in s["grafana"]["volumes"]}
    assert {"/etc/grafana/provisioning", "/var/lib/grafana/dashboards"} <= g


def test_an_mllm_backend_is_chosen_by_environment_variables(compose):
    env = dict(os.environ, FLARE_ARBITER_BACKENDS="oracle,openai", FLARE_ARBITER_DEFAULT="openai",
               OPENAI_BASE_URL="http://vllm:8000/v1", OPENAI_API_KEY="sk-test")
    r = run(["docker-compose", "-f", os.path.join(ROOT, "docker-compose.yml"), "config"], cwd=ROOT, env=env)
    import yaml
    arb = yaml.safe_load(r.stdout)["services"]["arbiter"]
    assert "--backends=oracle,openai" in arb["command"] and "--default_backend=openai" in arb["command"]
    assert "--openai_base_url=http://vllm:8000/v1" in arb["command"]
    assert arb["environment"]["OPENAI_API_KEY"] == "sk-test"


def test_every_image_entrypoint_is_a_binary_the_build_produces(compose, bin_dir):
    stages = dockerfile_stages()
    s = compose["services"]
    for name in FLARE_SERVICES:
        target = s[name]["build"]["target"]
        st = stages[target]
        ep = st["entrypoint"]
        assert ep and len(ep) == 1, f"{target}: entrypoint {ep}"
        binary = os.path.basename(ep[0])
        assert os.access(os.path.join(bin_dir, binary), os.X_OK), f"{target}: {binary} is not built"
        assert ("/src/build/bin/" + binary, "/usr/local/bin/", "build") in st["copies"], \
            f"{target} does not copy {binary} from the build stage"
        assert ("/src/build/bin/flare-health", "/usr/local/bin/", "build") in st["copies"], f"{target}: no probe"
        # The build stage builds it.
        assert binary in open(os.path.join(ROOT, "deploy", "docker", "Dockerfile")).read().split("--target", 1)[1]
        # No compilers in a runtime image.
        assert not {"build-essential", "cmake", "g++", "gcc", "ninja-build"} & set(st["apt"]), target
        assert st["from"] != "debian:bookworm" and stages[st["from"]]["from"] == "debian:bookworm-slim"
    # The orchestrator's compose entrypoint: the replica wrapper, which runs the image's binary.
    ep = s["orchestrator"]["entrypoint"]
    assert ep[4] == stages["orchestrator"]["entrypoint"][0]
    assert ("deploy/docker/expand-replicas.sh", ep[0], None) in stages["orchestrator"]["copies"]
    assert stages["build"]["from"] == "debian:bookworm"
    assert stages["prometheus"]["entrypoint"] == ["/usr/bin/prometheus"] and "prometheus" in stages["prometheus"]["apt"]


def test_the_build_stage_uses_the_install_script(compose):
    text = open(os.path.join(ROOT, "deploy", "docker", "Dockerfile")).read()
    assert "COPY scripts/install-deps.sh" in text and "RUN bash /src/scripts/install-deps.sh" in text


def _packages_of(paths):
    """{path: Debian package owning it}, in one dpkg query (usrmerge: /usr/lib is also /lib)."""
    queries = sorted({q for p in paths for q in (p, re.sub(r"^/usr", "", p))})
    out = subprocess.run(["dpkg", "-S", *queries], capture_output=True, text=True).stdout
    owner = {}
    for line in out.splitlines():
        pkg, _, path = line.partition(": ")
        owner[path] = pkg.split(":")[0]
    return {p: owner.get(p) or owner.get(re.sub(r"^/usr", "", p)) for p in paths}


def test_runtime_stages_install_every_library_the_binaries_link(bin_dir):
    stages = dockerfile_stages()
    base = {"libc6", "libgcc-s1", "libstdc++6"}  # in every Debian image
    links = {}  # binary -> {library: resolved path}
    for binary in ("flare", "flare-health", "flare-sim", "flare-policy", "flare-arbiter", "flare-orchestrator"):
        path = os.path.join(bin_dir, binary)
        needed = re.findall(r"\(NEEDED\)\s+Shared library: \[(.+?)\]", run(["readelf", "-d", path]).stdout)
        resolved = dict(re.findall(r"^\s*(\S+) => (/\S+)", run(["ldd", path]).stdout, re.M))
        links[binary] = {}
        for lib in needed:
            if lib.startswith("ld-linux"):
                continue  # the dynamic loader, libc6's
            assert lib in resolved, f"{binary}: {lib} does not resolve"
            links[binary][lib] = os.path.realpath(resolved[lib])
    owner = _packages_of([p for libs in links.values() for p in libs.values()])
    seen = set()
    for target in FLARE_SERVICES:
        have = set(stages[target]["apt"]) | base
        for binary in ["flare-health", f"flare-{target}"] + (["flare"] if target == "orchestrator" else []):
            for lib, path in links[binary].items():
                pkg = owner[path]
                assert pkg, f"no Debian package owns {path} ({lib}, linked by {binary})"
                assert pkg in have, f"the {target} image lacks {pkg} (for {lib}, linked by {binary})"
                seen.add(pkg)
    assert {"libtorch1.13", "libgrpc++1.51", "libmujoco2.2.2"} <= seen  # the check did look


def test_replica_wrapper_passes_every_address_of_the_name():
    w = os.path.join(ROOT, "deploy", "docker", "expand-replicas.sh")
    r = run([w, "--sim", "localhost:50051", "--", "/bin/echo", "flare-orchestrator", "--port=1"])
    assert r.stdout.strip() == "flare-orchestrator --port=1 --sim=127.0.0.1:50051"
    r = run([w, "--sim", "no-port", "--", "/bin/echo"], ok=False)
    assert r.returncode == 2 and "'no-port' is not NAME:PORT" in r.stderr
    r = run([w, "--sim", "no-such-host.invalid:1", "--", "/bin/echo"], ok=False,
            env=dict(os.environ, FLARE_RESOLVE_TIMEOUT_S="0"))
    assert r.returncode == 1 and "'no-such-host.invalid' does not resolve" in r.stderr


def test_health_probe_reports_serving_unreachable_and_bad_usage(farm, bin_dir):
    probe = os.path.join(bin_dir, "flare-health")
    for name in FLARE_SERVICES:
        for addr in farm.grpc[name]:
            r = run([probe, "--addr", addr])
            assert r.stdout.strip() == f"{addr} SERVING"
    port = free_port()
    r = run([probe, "--addr", f"127.0.0.1:{port}", "--timeout_s", "0.5"], ok=False)
    assert r.returncode == 1 and f"127.0.0.1:{port}: no answer within 0.5 s" in r.stderr
    r = run([probe, "--addr", farm.grpc["sim"][0], "--service", "no.such.Service"], ok=False)
    assert r.returncode == 1 and "(gRPC code 5)" in r.stderr
    r = run([probe], ok=False)
    assert r.returncode == 2 and "--addr host:port is required" in r.stderr
    r = run([probe, "--addr", "x", "--timeout_s", "-1"], ok=False)
    assert r.returncode == 2 and "--timeout_s must be a number in (0, 3600]" in r.stderr


def test_the_compose_topology_runs_its_default_evaluation(evaluated_farm):
    rows = evaluated_farm.client.results(evaluated_farm.eval_id)
    assert len(rows) == evaluated_farm.eval_size
    assert {r["method"] for r in rows} == set(evaluated_farm.orch_flags["eval_methods"].split(","))
    assert all(r["outcome"] in ("success", "failure") for r in rows), rows
