"""deploy/k8s checked offline: the Kustomize overlay's resources parse, selectors and ports line up,
every flag a container passes is one its binary knows, probes use the image's health probe, the sim
workers autoscale, the policy lands on accelerator nodes, the evaluation is a Job, pods carry scrape
annotations for the port that serves /metrics; every service serves TLS and checks the bearer token
from the Secrets, every client (links, probes, the Job) uses them, and make-secrets.sh's certificate
and token work with a real flare-sim configured as the manifests configure it."""
import os
import re
import socket
import subprocess

import pytest
import yaml

from conftest import ROOT, run
from test_deploy_compose import dockerfile_stages

K8S = os.path.join(ROOT, "deploy", "k8s")
KNOWN = {("v1", "Namespace"), ("v1", "Service"), ("v1", "PersistentVolumeClaim"), ("apps/v1", "Deployment"),
         ("autoscaling/v2", "HorizontalPodAutoscaler"), ("batch/v1", "Job")}


@pytest.fixture(scope="module")
def resources():
    kust = yaml.safe_load(open(os.path.join(K8S, "kustomization.yaml")))
    assert kust["kind"] == "Kustomization" and kust["namespace"] == "flare"
    out = []
    for f in kust["resources"]:
        for doc in yaml.safe_load_all(open(os.path.join(K8S, f))):
            assert doc, f"{f}: empty document"
            out.append(doc)
    listed = set(kust["resources"])
    on_disk = {f for f in os.listdir(K8S) if f.endswith(".yaml") and f != "kustomization.yaml"}
    assert listed == on_disk, f"files not in the kustomization: {on_disk - listed}"
    return out


def by_kind(resources, kind):
    return {r["metadata"]["name"]: r for r in resources if r["kind"] == kind}


def pod_specs(resources):
    for r in resources:
        if r["kind"] in ("Deployment", "Job"):
            yield r["metadata"]["name"], r["spec"]["template"]


def test_every_resource_has_a_known_kind_and_a_name(resources):
    for r in resources:
        assert (r["apiVersion"], r["kind"]) in KNOWN, (r["apiVersion"], r["kind"])
        assert re.fullmatch(r"[a-z0-9]([-a-z0-9]*[a-z0-9])?", r["metadata"]["name"]), r["metadata"]["name"]
    names = [(r["kind"], r["metadata"]["name"]) for r in resources]
    assert len(names) == len(set(names)), "duplicate resources"


def test_selectors_match_templates_and_services_find_named_ports(resources):
    deps = by_kind(resources, "Deployment")
    for name, d in deps.items():
        labels = d["spec"]["template"]["metadata"]["labels"]
        assert d["spec"]["selector"]["matchLabels"].items() <= labels.items(), name
    for name, svc in by_kind(resources, "Service").items():
        targets = [d for d in deps.values()
                   if svc["spec"]["selector"].items() <= d["spec"]["template"]["metadata"]["labels"].items()]
        assert len(targets) == 1, f"service {name} selects {len(targets)} deployments"
        ports = {p["name"]: p["containerPort"] for c in targets[0]["spec"]["template"]["spec"]["containers"]
                 for p in c["ports"]}
        for p in svc["spec"]["ports"]:
            assert p["targetPort"] in ports and ports[p["targetPort"]] == p["port"], (name, p)


def test_container_flags_are_flags_of_their_binaries(resources, bin_dir):
    stages = dockerfile_stages()
    helps = {}
    for name, tpl in pod_specs(resources):
        for c in tpl["spec"]["containers"]:
            image = c["image"].split("/")[-1].split(":")[0]
            entry = stages[image]["entrypoint"]
            command = c.get("command", entry)
            if command != entry:  # the replica wrapper, which runs the image's binary
                assert command[0] == "/usr/local/bin/flare-expand-replicas" and command[4] == entry[0], command
                flags = [command[1]] + c["args"]
            else:
                flags = c["args"]
            if entry[0] == "/usr/bin/python3":
                r = run(["/usr/bin/python3", "-m", "flare_client", *c["args"][:1], "--help"],
                        env=dict(os.environ, PYTHONPATH=os.path.join(ROOT, "clients", "python")))
            else:
                binary = os.path.join(bin_dir, os.path.basename(entry[0]))
                if binary not in helps:
                    helps[binary] = subprocess.run([binary, "--helpfull"], capture_output=True, text=True).stdout
                r = type("R", (), {"stdout": helps[binary]})
            for f in flags:
                if f.startswith("--"):
                    flag = f[2:].split("=")[0]
                    assert re.search(rf"--{flag}\b", r.stdout), f"{name}: {entry[0]} has no flag --{flag}"
            for probe in ("readinessProbe", "livenessProbe"):
                if probe in c:
                    cmd = c[probe]["exec"]["command"]
                    assert cmd[:2] == ["/usr/local/bin/flare-health", "--addr"], cmd
                    grpc_port = next(p["containerPort"] for p in c["ports"] if p["name"] == "grpc")
                    assert cmd[2] == f"127.0.0.1:{grpc_port}", cmd
            if entry[0] != "/usr/bin/python3":
                assert "readinessProbe" in c, f"{name}: no readiness probe"


def test_scrape_annotations_name_the_metrics_port(resources):
    for name, d in by_kind(resources, "Deployment").items():
        ann = d["spec"]["template"]["metadata"]["annotations"]
        assert ann["prometheus.io/scrape"] == "true" and ann["prometheus.io/path"] == "/metrics", name
        ports = {p["name"]: p["containerPort"] for c in d["spec"]["template"]["spec"]["containers"] for p in c["ports"]}
        assert int(ann["prometheus.io/port"]) == ports["metrics"], name
        args = d["spec"]["template"]["spec"]["containers"][0]["args"]
        assert f"--metrics_port={ports['metrics']}" in args and f"--port={ports['grpc']}" in args, name


def test_sim_autoscales_policy_on_accelerators_evaluation_is_a_job(resources):
    hpa = by_kind(resources, "HorizontalPodAutoscaler")["sim"]["spec"]
    assert hpa["scaleTargetRef"] == {"apiVersion": "apps/v1", "kind": "Deployment", "name": "sim"}
    assert 1 <= hpa["minReplicas"] < hpa["maxReplicas"]
    assert by_kind(resources, "Service")["sim"]["spec"]["clusterIP"] == "None"  # every replica resolvable
    pol = by_kind(resources, "Deployment")["policy"]["spec"]["template"]["spec"]
    assert pol["nodeSelector"] == {"flare.dev/accelerator": "true"}
    assert pol["containers"][0]["resources"]["limits"]["nvidia.com/gpu"] == "1"
    job = by_kind(resources, "Job")["evaluation"]["spec"]
    assert job["template"]["spec"]["restartPolicy"] in ("OnFailure", "Never")
    args = job["template"]["spec"]["containers"][0]["args"]
    assert args[0] == "eval" and args[args.index("--orchestrator") + 1] == "orchestrator:50054"
    claims = {v["persistentVolumeClaim"]["claimName"] for _, t in pod_specs(resources)
              for v in t["spec"].get("volumes", []) if "persistentVolumeClaim" in v}
    assert claims == set(by_kind(resources, "PersistentVolumeClaim"))


def test_kustomize_images_are_the_dockerfile_targets(resources):
    kust = yaml.safe_load(open(os.path.join(K8S, "kustomization.yaml")))
    stages = dockerfile_stages()
    used = {c["image"] for _, t in pod_specs(resources) for c in t["spec"]["containers"]}
    assert used == {i["name"] for i in kust["images"]}
    for image in used:
        assert image.split("/")[-1] in stages, image


SECRET_PATHS = {"flare-tls": "/etc/flare/tls", "flare-auth": "/etc/flare/auth"}


def mounted_files(tpl, container):
    """Path -> (secret, key) for every file of a Secret volume the container mounts."""
    volumes = {v["name"]: v for v in tpl["spec"].get("volumes", [])}
    out = {}
    for m in container.get("volumeMounts", []):
        secret = volumes[m["name"]].get("secret")
        if secret is None:
            continue
        keys = [i["key"] for i in secret["items"]] if "items" in secret else {
            "flare-tls": ["ca.crt", "tls.crt", "tls.key"], "flare-auth": ["token"]}[secret["secretName"]]
        for k in keys:
            out[f"{m['mountPath']}/{k}"] = (secret["secretName"], k)
    return out


def flag_values(args):
    out, i = {}, 0
    while i < len(args):
        a = args[i]
        if a.startswith("--") and "=" in a:
            k, v = a[2:].split("=", 1)
        elif a.startswith("--") and i + 1 < len(args) and not args[i + 1].startswith("--"):
            k, v = a[2:], args[i + 1]
            i += 1
        else:
            k, v = a.lstrip("-"), ""
        out[k] = v
        i += 1
    return out


def test_every_service_serves_tls_with_the_token_and_every_client_uses_them(resources):
    deps = by_kind(resources, "Deployment")
    assert set(deps) == {"sim", "policy", "arbiter", "orchestrator"}
    for name, d in deps.items():
        tpl = d["spec"]["template"]
        c = tpl["spec"]["containers"][0]
        files = mounted_files(tpl, c)
        flags = flag_values(c["args"])
        assert files[flags["tls_cert"]] == ("flare-tls", "tls.crt"), name
        assert files[flags["tls_key"]] == ("flare-tls", "tls.key"), name
        assert files[flags["auth_token_file"]] == ("flare-auth", "token"), name
        for probe in ("readinessProbe", "livenessProbe"):
            if probe in c:
                p = flag_values(c[probe]["exec"]["command"][1:])
                assert files[p["tls_ca"]] == ("flare-tls", "ca.crt") and p["tls_server_name"] == "flare", (name, probe)
    orch = flag_values(deps["orchestrator"]["spec"]["template"]["spec"]["containers"][0]["args"])
    assert orch["tls_ca"] == "/etc/flare/tls/ca.crt" and orch["tls_server_name"] == "flare"
    job = by_kind(resources, "Job")["evaluation"]["spec"]["template"]
    c = job["spec"]["containers"][0]
    files = mounted_files(job, c)
    flags = flag_values(c["args"][1:])
    assert files[flags["tls_ca"]] == ("flare-tls", "ca.crt") and flags["tls_server_name"] == "flare"
    assert files[flags["auth_token_file"]] == ("flare-auth", "token")
    assert ("flare-tls", "tls.key") not in files.values(), "the Job needs no private key"


def test_make_secrets_output_secures_a_real_service(bin_dir, tmp_path):
    """make-secrets.sh's files, mounted where the manifests mount them, start flare-sim as sim.yaml
    does; flare-health reaches it as the probes do (by IP, checking the name 'flare')."""
    run(["bash", os.path.join(K8S, "make-secrets.sh"), "--out", str(tmp_path), "--no-apply", "--days", "1"])
    run(["openssl", "verify", "-CAfile", str(tmp_path / "ca.crt"), str(tmp_path / "tls.crt")])
    assert len((tmp_path / "token").read_text().strip()) == 64
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k != "FLARE_AUTH_TOKEN"}
    sim = subprocess.Popen([os.path.join(bin_dir, "flare-sim"), "--host=127.0.0.1", f"--port={port}",
                            "--metrics_port=0", f"--tls_cert={tmp_path}/tls.crt", f"--tls_key={tmp_path}/tls.key",
                            f"--auth_token_file={tmp_path}/token"], stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True, env=env)
    try:
        r = run([os.path.join(bin_dir, "flare-health"), "--addr", f"127.0.0.1:{port}", "--timeout_s", "60",
                 "--tls_ca", str(tmp_path / "ca.crt"), "--tls_server_name", "flare"], ok=False, env=env)
        assert r.returncode == 0, r.stderr
        for name in ("sim", "orchestrator.flare.svc", "localhost"):  # other names the certificate carries
            r = run([os.path.join(bin_dir, "flare-health"), "--addr", f"127.0.0.1:{port}", "--timeout_s", "30",
                     "--tls_ca", str(tmp_path / "ca.crt"), "--tls_server_name", name], ok=False, env=env)
            assert r.returncode == 0, (name, r.stderr)
    finally:
        sim.terminate()
        sim.wait(timeout=30)
