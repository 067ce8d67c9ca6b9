# One image for both services of docker-compose.yml: the emulator (formation-sim) and the ground
# station (formation-gcs). BASE is a build argument so the image builds on any Debian-like Python
# 3.11 base, including one imported from a local debootstrap (tests/docker/test_compose.py).
ARG BASE=python:3.11-slim
FROM ${BASE}

# PIP_ARGS lets a build run with no network at all, e.g.
#   --build-arg PIP_ARGS="--no-index --find-links /src/.wheelhouse"
# after `pip wheel . -w .wheelhouse` on the host.
ARG PIP_ARGS=""
COPY . /src
RUN python3 -m venv /opt/formation \
 && /opt/formation/bin/pip install --no-cache-dir ${PIP_ARGS} /src \
 && mkdir -p /work /logs \
 && cp -r /src/missions /work/missions \
 && rm -rf /src
ENV PATH=/opt/formation/bin:$PATH \
    NUMBA_CACHE_DIR=/opt/formation/numba-cache \
    PYTHONUNBUFFERED=1
WORKDIR /work
# Compile every numba kernel once, at build time, so containers answer at once.
RUN python -m sim.warmup
CMD ["formation-gcs", "--help"]
