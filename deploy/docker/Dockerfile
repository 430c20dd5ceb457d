# flare images, built from Debian bookworm with the packages scripts/install-deps.sh installs.
# Multi-stage: the runtime image carries the binaries and shared libraries, no compilers.
FROM debian:bookworm AS build
COPY scripts/install-deps.sh /src/scripts/install-deps.sh
RUN FLARE_SKIP_TORCH=1 bash /src/scripts/install-deps.sh
COPY . /src
WORKDIR /src
RUN cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo && cmake --build build --target flare flare-sim

FROM debian:bookworm AS runtime
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends \
      libgrpc++1.51 libprotobuf32 libmujoco2.2.2 libosmesa6 libhdf5-103-1 libopencv-videoio406 \
      libopencv-imgproc406 libopencv-imgcodecs406 libprometheus-cpp-pull1.0 libabsl20220623 ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/build/bin/flare /src/build/bin/flare-sim /usr/local/bin/
COPY --from=build /src/configs /opt/flare/configs
ENV FLARE_CONFIG_DIR=/opt/flare/configs/tasks
EXPOSE 50051 9101
ENTRYPOINT ["/usr/local/bin/flare-sim"]
CMD ["--port", "50051", "--metrics_port", "9101"]
