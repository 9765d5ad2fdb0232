# syntax=docker/dockerfile:1
# navkf service image: `navkf run` as a non-root user, config from a mounted file (or env).
#
#   docker build -f docker/Dockerfile -t navkf:0.1.0 .        (from the repository root)
#   docker compose -f docker/compose.yaml up                   (router + service + echo)
#
# Not built by this repository's CI (no container engine there): tests/deploy/test_container.py
# lints this file (hadolint), checks compose.yaml against the Compose Specification schema,
# and checks that every navkf command run here is one the test suite runs.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# -- build: a virtual environment with navkf and its pinned dependencies -------------------------
FROM ${PYTHON_IMAGE} AS build
# A C compiler lets the install compile the estimator's hot path (mypyc, setup.py); without one
# it would install the pure-Python fallback (~4x slower per sample). Only this stage has it.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY requirements.lock pyproject.toml setup.py README.md ./
COPY src ./src
# -c requirements.lock: every dependency at the version the tests ran with (the lock also pins
# the dev tools; a constraint only applies to what navkf actually requires)
RUN python -m venv /opt/navkf \
    && /opt/navkf/bin/pip install --no-cache-dir --upgrade "pip==26.3.1" \
    && /opt/navkf/bin/pip install --no-cache-dir -c requirements.lock . \
    && /opt/navkf/bin/navkf --version

# -- runtime: the venv, a config, an unprivileged user -----------------------------------------
FROM ${PYTHON_IMAGE} AS runtime
LABEL org.opencontainers.image.title="navkf" \
      org.opencontainers.image.description="1-D navigation estimator service (Zenoh, MCAP)" \
      org.opencontainers.image.licenses="MIT"
RUN groupadd --system --gid 10001 navkf \
    && useradd --system --uid 10001 --gid navkf --home-dir /var/lib/navkf --create-home \
       --shell /usr/sbin/nologin navkf
COPY --from=build /opt/navkf /opt/navkf
COPY docker/navkf.toml /etc/navkf/navkf.toml
# NAVKF_CONFIG: the TOML to run (mount yours over /etc/navkf/navkf.toml or point elsewhere);
# NAVKF_VEHICLE: overrides [vehicle] name (one image, many vehicles). STATE_DIRECTORY is where
# logs go when [log] dir is empty, as under systemd.
ENV PATH=/opt/navkf/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    NAVKF_CONFIG=/etc/navkf/navkf.toml \
    NAVKF_VEHICLE="" \
    STATE_DIRECTORY=/var/lib/navkf
USER 10001:10001
WORKDIR /var/lib/navkf
VOLUME ["/var/lib/navkf"]
# The service itself answers: its liveliness token, then a get of its status over Zenoh (through
# the router the config connects to, with the config's certificate). Not a process grep.
HEALTHCHECK --interval=15s --timeout=10s --start-period=30s --retries=3 \
    CMD ["/bin/sh", "-c", "exec navkf health --config \"$NAVKF_CONFIG\" ${NAVKF_VEHICLE:+--vehicle \"$NAVKF_VEHICLE\"} --timeout 3"]
# exec: navkf is PID 1's only child under `init: true` (or PID 1), and gets SIGTERM itself:
# sources stop, the MCAP log is finished, Zenoh closed, exit 0.
ENTRYPOINT ["/bin/sh", "-c", "exec navkf run --config \"$NAVKF_CONFIG\" ${NAVKF_VEHICLE:+--vehicle \"$NAVKF_VEHICLE\"} \"$@\"", "navkf-run"]
CMD []
