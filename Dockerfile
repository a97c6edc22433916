# bouncemap: one image for the coordinator and the workers.
# Build: docker build -t bouncemap .   (docker-compose.yml builds it too)
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin bouncemap

FROM debian:bookworm-slim
# Vulkan loader and Mesa's drivers (the GPU backend talks Vulkan; on NVIDIA hosts the
# container toolkit mounts the NVIDIA ICD when the graphics capability is requested),
# fonts for PNG maps, CA certificates for HTTPS coordinators.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libvulkan1 mesa-vulkan-drivers fonts-dejavu-core ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/bouncemap /usr/local/bin/bouncemap
RUN useradd --create-home --uid 10001 bouncemap && mkdir -p /data /work && chown bouncemap /data /work
USER bouncemap
EXPOSE 8470
# SIGTERM: the coordinator shuts down gracefully; a worker checkpoints and hands its job back.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/bouncemap"]
CMD ["serve", "--bind", "0.0.0.0:8470", "--data-dir", "/data"]
