# mrpca on one Docker host: the job server (api), a Dask scheduler and Dask workers, all
# from the one image, sharing one named volume (see docs/deploy.md).
#
#   export MRPCA_API_KEYS="$(python3 -c 'import secrets; print(secrets.token_urlsafe(32))')"
#   docker compose -f docker/compose.yaml up -d --build --scale worker=4
#   curl -H "Authorization: Bearer $MRPCA_API_KEYS" http://127.0.0.1:8080/jobs
#
# Variables read from the shell or from an .env file beside this file (docs/configuration.md
# lists every mrpca setting; only these are wired here):
#
#   MRPCA_API_KEYS          required: the API keys, comma-separated. Never written here: the
#                           api refuses to start without keys on its public address.
#   MRPCA_PUBLISH           host address:port the api is published on
#                           (default 127.0.0.1:8080: this host only; 0.0.0.0:8080 for all)
#   MRPCA_IMAGE             the image name and tag (default mrpca:0.1.0)
#   MRPCA_JOBS              jobs the api runs at the same time (default 2)
#   MRPCA_TILE_POINTS       target points per tile of every job (default 1000000)
#   MRPCA_MAX_UPLOAD_BYTES  largest upload accepted, bytes (default 16 GiB)
#   MRPCA_WORKER_MEMORY     memory of each worker container (its limit and reservation),
#                           also its Dask memory limit (default 6g). A task holds one tile and its halo: a worker
#                           grows by at most about 4 KB per tile point over its idle size
#                           (~0.3 GB), so 4.3 GB at the default 1e6 points per tile, and
#                           Dask pauses a worker at 80% of its limit. Scale it with
#                           MRPCA_TILE_POINTS.
#   MRPCA_WORKER_CPUS       CPUs of each worker container (default 1; one Dask thread)
#
# Uploads, tile shards, stage outputs, results and the job store all live on the volume
# `data`, mounted at /data in the api and in every worker: a worker reads and writes the
# shards of a job under /data/jobs/<id>/work, the same path the api gives it.

name: mrpca

x-image: &image
  image: ${MRPCA_IMAGE:-mrpca:0.1.0}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true                 # reaps the processes a Dask nanny starts; forwards signals
  restart: unless-stopped

services:
  scheduler:
    <<: *image
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786",
              "--dashboard-address", ":8787"]
    healthcheck:
      test: ["CMD", "mrpca-healthcheck", "http://127.0.0.1:8787/health"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  worker:
    <<: *image
    # one thread a worker: mrpca's compiled kernel uses the worker's thread count, so
    # scale with more workers (--scale worker=N), not more threads
    command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "1",
              "--nthreads", "1", "--memory-limit", "${MRPCA_WORKER_MEMORY:-6g}",
              "--dashboard-address", ":8788"]
    depends_on:
      scheduler:
        condition: service_healthy
    volumes:
      - data:/data
    deploy:
      resources:
        limits:
          memory: ${MRPCA_WORKER_MEMORY:-6g}
          cpus: "${MRPCA_WORKER_CPUS:-1}"
        reservations:
          memory: ${MRPCA_WORKER_MEMORY:-6g}
    healthcheck:
      test: ["CMD", "mrpca-healthcheck", "http://127.0.0.1:8788/health"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 30s

  api:
    <<: *image
    command: ["mrpca", "serve", "--scheduler", "tcp://scheduler:8786", "--host", "0.0.0.0",
              "--port", "8080", "--data-dir", "/data"]
    environment:
      MRPCA_API_KEYS: ${MRPCA_API_KEYS:?set MRPCA_API_KEYS to one or more comma-separated API keys}
      # empty means "not set": the server's own default applies
      MRPCA_JOBS: ${MRPCA_JOBS:-}
      MRPCA_TILE_POINTS: ${MRPCA_TILE_POINTS:-}
      MRPCA_MAX_UPLOAD_BYTES: ${MRPCA_MAX_UPLOAD_BYTES:-}
    ports:
      - "${MRPCA_PUBLISH:-127.0.0.1:8080}:8080"
    depends_on:
      scheduler:
        condition: service_healthy
    volumes:
      - data:/data
    healthcheck:
      test: ["CMD", "mrpca-healthcheck", "http://127.0.0.1:8080/healthz"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 60s

volumes:
  data:
