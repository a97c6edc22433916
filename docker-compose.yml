# bouncemap: a coordinator with its database on a volume, and GPU workers (one per
# device). Tokens come from the environment (an .env file beside this one):
#   BOUNCEMAP_SUBMIT_TOKEN=...   BOUNCEMAP_WORKER_TOKEN=...
# Start: docker compose up -d --build; scale GPU workers by adding one service per
# device (device_ids) or run `bouncemap work` on other hosts against port 8470.
# Each worker sees its one device (device_ids) and runs one GPU runner on it.
name: bouncemap

x-worker: &worker
  image: bouncemap:latest
  depends_on:
    coordinator:
      condition: service_healthy
  restart: unless-stopped
  # A worker checkpoints and hands its job back on SIGTERM: give it time.
  stop_grace_period: 2m
  environment:
    BOUNCEMAP_WORKER_TOKEN: ${BOUNCEMAP_WORKER_TOKEN:?set BOUNCEMAP_WORKER_TOKEN}
    NVIDIA_DRIVER_CAPABILITIES: compute,utility,graphics
    RUST_LOG: info

services:
  coordinator:
    build: .
    image: bouncemap:latest
    # The workers reach it as `coordinator` (a Host name it must accept; add the
    # machine's DNS name the same way, e.g. BOUNCEMAP_PUBLIC_NAMES=coordinator,maps.example.org).
    command: ["serve", "--bind", "0.0.0.0:8470", "--data-dir", "/data", "--public-name", "coordinator"]
    environment:
      BOUNCEMAP_SUBMIT_TOKEN: ${BOUNCEMAP_SUBMIT_TOKEN:?set BOUNCEMAP_SUBMIT_TOKEN}
      BOUNCEMAP_WORKER_TOKEN: ${BOUNCEMAP_WORKER_TOKEN:?set BOUNCEMAP_WORKER_TOKEN}
      RUST_LOG: info
    ports:
      - "8470:8470"
    volumes:
      - bouncemap-data:/data
    restart: unless-stopped
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "/usr/local/bin/bouncemap", "status", "--server", "http://127.0.0.1:8470", "--token", "${BOUNCEMAP_SUBMIT_TOKEN}"]
      interval: 10s
      timeout: 5s
      retries: 5

  worker-gpu0:
    <<: *worker
    command: ["work", "--gpus", "all", "--server", "http://coordinator:8470", "--name", "gpu0", "--work-dir", "/work", "--checkpoint-every-s", "600"]
    volumes:
      - worker-gpu0:/work
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["0"]
              capabilities: [gpu, compute, utility, graphics]

  worker-gpu1:
    <<: *worker
    command: ["work", "--gpus", "all", "--server", "http://coordinator:8470", "--name", "gpu1", "--work-dir", "/work", "--checkpoint-every-s", "600"]
    volumes:
      - worker-gpu1:/work
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["1"]
              capabilities: [gpu, compute, utility, graphics]

volumes:
  bouncemap-data:
  worker-gpu0:
  worker-gpu1:
