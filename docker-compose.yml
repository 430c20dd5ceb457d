# A first single-machine farm: flare-sim replicas (docker compose up --scale sim=N).
# The policy, arbiter and orchestrator services join as their issues land.
services:
  sim:
    build:
      context: .
      dockerfile: deploy/docker/Dockerfile
    image: flare/sim:dev
    command: ["--port", "50051", "--metrics_port", "9101", "--max_sessions", "64"]
    expose:
      - "50051"
      - "9101"
    restart: unless-stopped
