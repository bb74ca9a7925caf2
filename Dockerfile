# Builds and runs `wayfaster` (the console on the simulator) in a Debian container.
# The build stage compiles the binary and the browser console (Debian trixie's Node is 20, which
# vite needs) and takes ONNX Runtime's library from the onnxruntime wheel; the runtime stage
# carries lavapipe (the simulator's CPU Vulkan adapter), the built files and that library, and
# runs as an unprivileged user with the recordings on a volume.
# tests/e2e/dockerfile.rs checks these facts; no test builds the image (CI has no Docker daemon).
FROM rust:1.95-trixie AS build
RUN apt-get update && apt-get install -y --no-install-recommends nodejs npm python3-pip unzip \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cd web && npm ci --no-audit --no-fund && npm run build
RUN cargo build --release --locked -p server
RUN python3 -m pip download --no-deps --only-binary=:all: --platform manylinux_2_28_x86_64 \
        --python-version 3.11 onnxruntime==1.32.0 -d /tmp/ort \
    && mkdir -p /opt/onnxruntime \
    && unzip -j /tmp/ort/onnxruntime-*.whl 'onnxruntime/capi/libonnxruntime*.so*' -d /opt/onnxruntime

FROM debian:trixie-slim
RUN apt-get update && apt-get install -y --no-install-recommends \
        mesa-vulkan-drivers libvulkan1 ca-certificates && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin wayfaster \
    && mkdir -p /data/recordings && chown -R wayfaster /data
COPY --from=build /src/target/release/wayfaster /usr/local/bin/wayfaster
COPY --from=build /src/web/dist /opt/wayfaster/web
COPY --from=build /src/models /opt/wayfaster/models
COPY --from=build /opt/onnxruntime /opt/onnxruntime
ENV XDG_RUNTIME_DIR=/tmp \
    WAYFASTER_WEB_DIR=/opt/wayfaster/web \
    WAYFASTER_MODEL=/opt/wayfaster/models/lite.onnx \
    WAYFASTER_RECORDINGS=/data/recordings \
    ORT_DYLIB_PATH=/opt/onnxruntime/libonnxruntime.so.1.32.0
VOLUME ["/data"]
WORKDIR /data
USER wayfaster
EXPOSE 8080
# `docker stop` sends SIGTERM, which the server handles like Ctrl-C: the recording is finished.
STOPSIGNAL SIGTERM
# The image has no curl: bash's /dev/tcp asks the health endpoint.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /api/health HTTP/1.0\\r\\n\\r\\n' >&3 && grep -q '\"ok\":true' <&3"]
ENTRYPOINT ["wayfaster"]
CMD ["run", "--bind", "0.0.0.0:8080"]
