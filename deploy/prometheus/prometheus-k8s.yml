# Prometheus inside the cluster (deploy/k8s), with the same job names as the compose configuration so
# the same rules and dashboard apply. Debian's Prometheus has no Kubernetes service discovery, so the
# targets come from cluster DNS: the sim Service is headless, and its name resolves to every pod.
# (A Prometheus with Kubernetes discovery can use the pods' prometheus.io/* annotations instead.)
# Load it as a ConfigMap with the rules/ directory next to it; see docs/deployment.md.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - rules/recording.yml
  - rules/alerts.yml

scrape_configs:
  - job_name: flare-sim
    dns_sd_configs:
      - {names: [sim.flare.svc.cluster.local], type: A, port: 9101, refresh_interval: 30s}
  - job_name: flare-policy
    dns_sd_configs:
      - {names: [policy.flare.svc.cluster.local], type: A, port: 9102}
  - job_name: flare-arbiter
    dns_sd_configs:
      - {names: [arbiter.flare.svc.cluster.local], type: A, port: 9103}
  - job_name: flare-orchestrator
    dns_sd_configs:
      - {names: [orchestrator.flare.svc.cluster.local], type: A, port: 9104}
