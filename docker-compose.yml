# The single-machine evaluation farm. `docker compose up` builds the images, starts the simulator
# replicas, the policy server (models/vla_lowdim), the arbiter (the oracle; an MLLM backend by
# environment variables), the orchestrator running the default evaluation, Prometheus and Grafana
# (http://localhost:3000, the "flare farm" dashboard). More simulators: `docker compose up --scale sim=4`.
# Settings by environment (or an .env file next to this one), each with its default:
#   FLARE_EVAL_TASKS=stack_d0   FLARE_EVAL_METHODS=base,retry  FLARE_EVAL_TRIALS=10
#   (the shipped models/vla_lowdim has task adapters for stack_d0, stack_three_d0 and coffee_d0, and
#   stack_three_d0's cubeC reset adapter; oracle runs in-process or with the arbiter, flare needs an MLLM)
#   FLARE_EVAL_ID=compose       FLARE_EVAL_HORIZON=0 (the task's)  FLARE_EVAL_CONCURRENCY=2
#   FLARE_MODEL=/models/vla_lowdim (inside the container; ./models is mounted at /models)
#   FLARE_ARBITER_BACKENDS=oracle  FLARE_ARBITER_DEFAULT=oracle  (e.g. oracle,openai + openai)
#   OPENAI_BASE_URL, OPENAI_MODEL, OPENAI_API_KEY, GEMINI_MODEL, GEMINI_API_KEY
# Plaintext and no bearer token: one machine, the orchestrator published on 127.0.0.1 only (TLS and
# the token are on in deploy/k8s; docs/deployment.md, Security, says how to add them here).
# See docs/deployment.md.
x-build: &build
  context: .
  dockerfile: deploy/docker/Dockerfile

services:
  sim:
    build: {<<: *build, target: sim}
    image: flare/sim:dev
    command: ["--port=50051", "--metrics_port=9101", "--max_sessions=64"]
    expose: ["50051", "9101"]
    healthcheck:
      test: ["CMD", "/usr/local/bin/flare-health", "--addr", "127.0.0.1:50051"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 10s
    restart: unless-stopped

  policy:
    build: {<<: *build, target: policy}
    image: flare/policy:dev
    command: ["--port=50052", "--metrics_port=9102", "--model=${FLARE_MODEL:-/models/vla_lowdim}", "--threads=2"]
    expose: ["50052", "9102"]
    volumes:
      - ./models:/models:ro
    healthcheck:
      test: ["CMD", "/usr/local/bin/flare-health", "--addr", "127.0.0.1:50052"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 30s
    restart: unless-stopped

  arbiter:
    build: {<<: *build, target: arbiter}
    image: flare/arbiter:dev
    command: ["--port=50053", "--metrics_port=9103", "--backends=${FLARE_ARBITER_BACKENDS:-oracle}",
              "--default_backend=${FLARE_ARBITER_DEFAULT:-oracle}",
              "--openai_base_url=${OPENAI_BASE_URL:-https://api.openai.com/v1}",
              "--openai_model=${OPENAI_MODEL:-gpt-4o}", "--gemini_model=${GEMINI_MODEL:-gemini-2.5-pro}"]
    expose: ["50053", "9103"]
    environment:
      OPENAI_API_KEY: ${OPENAI_API_KEY:-}
      GEMINI_API_KEY: ${GEMINI_API_KEY:-}
    healthcheck:
      test: ["CMD", "/usr/local/bin/flare-health", "--addr", "127.0.0.1:50053"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 10s
    restart: unless-stopped

  orchestrator:
    build: {<<: *build, target: orchestrator}
    image: flare/orchestrator:dev
    # The wrapper resolves every replica of the sim service (--scale sim=N) and passes them all.
    entrypoint: ["/usr/local/bin/flare-expand-replicas", "--sim", "sim:50051", "--",
                 "/usr/local/bin/flare-orchestrator"]
    command: ["--port=50054", "--metrics_port=9104", "--policy=policy:50052", "--arbiter=arbiter:50053",
              "--out_dir=/results", "--eval_tasks=${FLARE_EVAL_TASKS:-stack_d0}",
              "--eval_methods=${FLARE_EVAL_METHODS:-base,retry}", "--eval_trials=${FLARE_EVAL_TRIALS:-10}",
              "--eval_id=${FLARE_EVAL_ID:-compose}", "--eval_horizon=${FLARE_EVAL_HORIZON:-0}",
              "--eval_concurrency=${FLARE_EVAL_CONCURRENCY:-2}"]
    ports: ["127.0.0.1:50054:50054"]
    volumes:
      - ./out/results:/results
      - ./datasets:/datasets:ro
    depends_on:
      sim: {condition: service_healthy}
      policy: {condition: service_healthy}
      arbiter: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "/usr/local/bin/flare-health", "--addr", "127.0.0.1:50054"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s
    restart: unless-stopped

  prometheus:
    build: {<<: *build, target: prometheus}
    image: flare/prometheus:dev
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus",
              "--storage.tsdb.retention.time=30d"]
    ports: ["127.0.0.1:9090:9090"]
    volumes:
      - ./deploy/prometheus:/etc/prometheus:ro
      - prometheus-data:/prometheus
    restart: unless-stopped

  grafana:
    image: grafana/grafana:9.5.3
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/flare-farm.json
    ports: ["127.0.0.1:3000:3000"]
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    depends_on: [prometheus]
    restart: unless-stopped

volumes:
  prometheus-data:
  grafana-data:
