# flare images, built from Debian bookworm with the packages scripts/install-deps.sh installs.
# Multi-stage: the build stage compiles every service; the runtime stages carry the binaries and the
# shared libraries they link (tests/deploy/test_deploy_compose.py checks this list against `ldd` of the
# built binaries), no compilers. One target per service:
#   docker build -f deploy/docker/Dockerfile --target sim .       (also policy, arbiter, orchestrator,
#   client, prometheus); docker-compose.yml builds the services, deploy/k8s also uses client.
FROM debian:bookworm AS build
COPY scripts/install-deps.sh /src/scripts/install-deps.sh
RUN bash /src/scripts/install-deps.sh
COPY . /src
WORKDIR /src
RUN cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
 && cmake --build build --target flare flare-health flare-sim flare-policy flare-arbiter flare-orchestrator \
      flare_python_stubs

FROM debian:bookworm-slim AS runtime
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends \
      libabsl20220623 libgrpc++1.51 libgrpc29 libprotobuf32 libmujoco2.2.2 libosmesa6 libglapi-mesa \
      libhdf5-103-1 libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 libopencv-videoio406 \
      libprometheus-cpp-core1.0 libprometheus-cpp-pull1.0 libtorch1.13 libsqlite3-0 libcurl4 libjpeg62-turbo \
      libgomp1 libssl3 ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/build/bin/flare-health /usr/local/bin/
COPY --from=build /src/configs /opt/flare/configs
ENV FLARE_CONFIG_DIR=/opt/flare/configs/tasks FLARE_PROMPT_DIR=/opt/flare/configs/prompts
WORKDIR /opt/flare
RUN useradd --system --uid 10001 --home-dir /opt/flare flare
USER flare

FROM runtime AS sim
COPY --from=build /src/build/bin/flare-sim /usr/local/bin/
EXPOSE 50051 9101
ENTRYPOINT ["/usr/local/bin/flare-sim"]
CMD ["--port=50051", "--metrics_port=9101"]

FROM runtime AS policy
COPY --from=build /src/build/bin/flare-policy /usr/local/bin/
EXPOSE 50052 9102
ENTRYPOINT ["/usr/local/bin/flare-policy"]
CMD ["--port=50052", "--metrics_port=9102", "--model=/models/vla_lowdim"]

FROM runtime AS arbiter
COPY --from=build /src/build/bin/flare-arbiter /usr/local/bin/
EXPOSE 50053 9103
ENTRYPOINT ["/usr/local/bin/flare-arbiter"]
CMD ["--port=50053", "--metrics_port=9103"]

FROM runtime AS orchestrator
COPY --from=build /src/build/bin/flare-orchestrator /src/build/bin/flare /usr/local/bin/
COPY deploy/docker/expand-replicas.sh /usr/local/bin/flare-expand-replicas
EXPOSE 50054 9104
ENTRYPOINT ["/usr/local/bin/flare-orchestrator"]
CMD ["--port=50054", "--metrics_port=9104", "--out_dir=/results"]

# The Python client (python3 -m flare_client), with the stubs the build generated: the k8s evaluation Job.
FROM debian:bookworm-slim AS client
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends python3-grpcio python3-protobuf \
      python3-numpy \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/clients/python /opt/flare/clients/python
COPY --from=build /src/build/python_gen /opt/flare/python_gen
ENV PYTHONPATH=/opt/flare/clients/python FLARE_CLIENT_GEN_DIR=/opt/flare/python_gen
RUN useradd --system --uid 10001 flare
USER flare
ENTRYPOINT ["/usr/bin/python3", "-m", "flare_client"]

# Prometheus from Debian's package (the version the tests check the configuration with).
FROM debian:bookworm-slim AS prometheus
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends prometheus \
    && rm -rf /var/lib/apt/lists/* && mkdir -p /prometheus && chown prometheus /prometheus
COPY deploy/prometheus /etc/prometheus
EXPOSE 9090
USER prometheus
ENTRYPOINT ["/usr/bin/prometheus"]
CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus"]
