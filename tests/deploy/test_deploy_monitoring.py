"""Prometheus and Grafana against the running topology: a real Prometheus (Debian's) scrapes every
service during the evaluations, its rules load, and every query of the provisioned dashboard
returns data. The configuration files themselves are checked by promtool (cmake/deploy.cmake)."""
import json
import os
import urllib.request

import yaml

from conftest import ROOT, prom_query, wait_for

DASHBOARD = os.path.join(ROOT, "deploy", "grafana", "dashboards", "flare-farm.json")


def dashboard_queries():
    d = json.load(open(DASHBOARD))
    return [(p["title"], t["expr"]) for p in d["panels"] for t in p["targets"]]


def concrete(expr):
    # Grafana's variables: the dashboard's "All" for $task/$method, and a window of several scrapes.
    return expr.replace("$task", ".*").replace("$method", ".*").replace("$__rate_interval", "1m")


def test_grafana_provisioning_points_at_the_dashboard_and_prometheus():
    ds = yaml.safe_load(open(os.path.join(ROOT, "deploy", "grafana", "provisioning", "datasources",
                                          "prometheus.yml")))["datasources"]
    assert [(d["type"], d["url"]) for d in ds] == [("prometheus", "http://prometheus:9090")]
    prov = yaml.safe_load(open(os.path.join(ROOT, "deploy", "grafana", "provisioning", "dashboards",
                                            "flare.yml")))["providers"]
    assert prov[0]["options"]["path"] == "/var/lib/grafana/dashboards"
    d = json.load(open(DASHBOARD))
    uids = {t["datasource"]["uid"] for p in d["panels"] for t in p["targets"]}
    assert uids == {ds[0]["uid"]}
    titles = " | ".join(p["title"] for p in d["panels"])
    for needed in ("Success rate", "Episodes per minute", "Resets by task and object", "Adapter swaps",
                   "p50 / p99", "Services up"):
        assert needed in titles, titles


def test_every_service_is_scraped_and_up(evaluated_farm):
    port = evaluated_farm.prom_port
    up = {(r["metric"]["job"], r["metric"]["instance"]): r["value"][1] for r in prom_query(port, "up")}
    want = {("flare-sim", a) for a in evaluated_farm.metrics["sim"]} | \
           {(f"flare-{s}", evaluated_farm.metrics[s][0]) for s in ("policy", "arbiter", "orchestrator")}
    assert set(up) == want
    assert set(up.values()) == {"1"}


def test_rules_load_and_no_alert_fires_on_a_healthy_farm(evaluated_farm):
    url = f"http://127.0.0.1:{evaluated_farm.prom_port}/api/v1/rules"
    groups = json.loads(urllib.request.urlopen(url, timeout=10).read())["data"]["groups"]
    rules = {r["name"]: r for g in groups for r in g["rules"]}
    assert {"flare:success_rate:ratio", "flare:success_rate:wilson_lower95", "FlareServiceDown",
            "FlareSuccessRateBelowLastRun"} <= set(rules)
    assert all(r["health"] == "ok" for r in rules.values()), {n: r.get("lastError") for n, r in rules.items()}
    assert rules["FlareServiceDown"]["state"] == "inactive"


def test_the_recorded_success_rate_matches_the_stored_results(evaluated_farm):
    rows = [r for e in evaluated_farm.evaluations for r in evaluated_farm.client.results(e)]
    want = {}
    for r in rows:
        s, n = want.get((r["task"], r["method"]), (0, 0))
        want[(r["task"], r["method"])] = (s + (r["outcome"] == "success"), n + (r["outcome"] != "error"))
    got = {(r["metric"]["task"], r["metric"]["method"]): float(r["value"][1])
           for r in prom_query(evaluated_farm.prom_port, "flare:episodes:sum")}
    assert got == {k: float(n) for k, (s, n) in want.items()}
    rate = {(r["metric"]["task"], r["metric"]["method"]): float(r["value"][1])
            for r in prom_query(evaluated_farm.prom_port, "flare:success_rate:ratio")}
    assert rate == {k: s / n for k, (s, n) in want.items()}


def test_every_dashboard_query_returns_data(evaluated_farm):
    port = evaluated_farm.prom_port
    empty = []
    for title, expr in dashboard_queries():
        if not prom_query(port, concrete(expr)):
            empty.append(f"{title}: {expr}")
    assert not empty, "queries without data:\n" + "\n".join(empty)
    # Resets and swaps came from the toppled-pod evaluation.
    resets = prom_query(port, "sum by (task, object) (flare_orchestrator_resets_total)")
    assert {(r["metric"]["task"], r["metric"]["object"]) for r in resets} == {("coffee_d0", "coffee_pod")}
