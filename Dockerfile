# Builds and runs `wayfaster` (the console on the simulator) in a Debian container.
# The build stage compiles the binary and the browser console; the runtime stage carries
# lavapipe (the simulator's CPU Vulkan adapter) and the built files.
FROM rust:1.95-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends nodejs npm \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cd web && npm ci --no-audit --no-fund && npm run build
RUN cargo build --release --locked -p server

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends \
        mesa-vulkan-drivers libvulkan1 ca-certificates && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/wayfaster /usr/local/bin/wayfaster
COPY --from=build /src/web/dist /opt/wayfaster/web
COPY --from=build /src/models /opt/wayfaster/models
ENV XDG_RUNTIME_DIR=/tmp WAYFASTER_WEB_DIR=/opt/wayfaster/web WAYFASTER_MODEL=/opt/wayfaster/models/lite.onnx
WORKDIR /data
EXPOSE 8080
ENTRYPOINT ["wayfaster"]
CMD ["run", "--bind", "0.0.0.0:8080"]
