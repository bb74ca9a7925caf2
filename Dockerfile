# Builds and runs `wayfaster` (the console on the simulator) in a Debian container.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p server

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends \
        mesa-vulkan-drivers libvulkan1 ca-certificates && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/wayfaster /usr/local/bin/wayfaster
COPY --from=build /src/web/dist /opt/wayfaster/web
COPY --from=build /src/models /opt/wayfaster/models
ENV XDG_RUNTIME_DIR=/tmp WAYFASTER_WEB_DIR=/opt/wayfaster/web
WORKDIR /data
EXPOSE 8080
ENTRYPOINT ["wayfaster"]
CMD ["run", "--bind", "0.0.0.0:8080"]
