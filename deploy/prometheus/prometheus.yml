# Prometheus for the docker compose farm: every flare service, by its compose service name. The sim
# job discovers every replica of `docker compose up --scale sim=N` through Docker's DNS.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - rules/recording.yml
  - rules/alerts.yml

scrape_configs:
  - job_name: flare-sim
    dns_sd_configs:
      - names: [sim]
        type: A
        port: 9101
        refresh_interval: 10s
  - job_name: flare-policy
    static_configs:
      - targets: ["policy:9102"]
  - job_name: flare-arbiter
    static_configs:
      - targets: ["arbiter:9103"]
  - job_name: flare-orchestrator
    static_configs:
      - targets: ["orchestrator:9104"]
