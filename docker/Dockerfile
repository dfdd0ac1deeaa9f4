# syntax=docker/dockerfile:1
#
# One image for every part of an mrpca deployment (see docs/deploy.md):
#
#   mrpca serve        the job server (the default command)
#   dask scheduler     the Dask scheduler
#   dask worker ADDR   a Dask worker; mrpca is installed, so it can run mrpca's tasks
#
# Build from the repository root:  docker build -f docker/Dockerfile -t mrpca:0.1.0 .

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# -- builder: the project's wheel and every dependency's, nothing installed ---------------
FROM ${PYTHON_IMAGE} AS builder
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README* ./
COPY core core
COPY worker worker
COPY service service
# the service extra includes the worker extra (dask, distributed); requirements.txt pins
# the final stage to this very version of mrpca
RUN pip wheel --wheel-dir /wheels ".[service]" \
    && python -c "import tomllib; v = tomllib.load(open('pyproject.toml', 'rb'))['project']['version']; print(f'mrpca[service]=={v}')" > /wheels/requirements.txt

# -- final: the wheels installed, no compiler, no source tree, a non-root user ------------
FROM ${PYTHON_IMAGE}
ARG UID=10001
# NUMBA_CACHE_DIR: the compiled kernels' cache must be writable by any uid the image runs
# as (site-packages is not), or importing mrpca fails
ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MRPCA_HOST=0.0.0.0 \
    MRPCA_PORT=8080 \
    MRPCA_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/tmp/numba-cache
# --no-index: only the wheels the builder made; then the commands must start (a broken
# image fails its build, not its first job)
RUN --mount=type=bind,from=builder,source=/wheels,target=/wheels \
    pip install --no-index --find-links=/wheels --requirement /wheels/requirements.txt \
    && NUMBA_CACHE_DIR=/tmp/build-check python -c "import mrpca.core.rpca_numba, mrpca.worker, mrpca.service.app" \
    && mrpca serve --help > /dev/null \
    && rm -rf /tmp/build-check \
    && groupadd --system --gid "${UID}" mrpca \
    && useradd --system --uid "${UID}" --gid mrpca --create-home --home-dir /home/mrpca mrpca \
    && mkdir -p /data \
    && chown mrpca:mrpca /data
COPY --chmod=0755 docker/healthcheck.py /usr/local/bin/mrpca-healthcheck
# numeric, so that Kubernetes can check runAsNonRoot
USER ${UID}:${UID}
WORKDIR /home/mrpca
# a named volume mounted here starts with this folder's owner (the mrpca user)
VOLUME ["/data"]
# 8080: mrpca serve; 8786/8787: dask scheduler and its HTTP (/health) when run as one
EXPOSE 8080 8786 8787
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
    CMD ["mrpca-healthcheck"]
CMD ["mrpca", "serve"]
