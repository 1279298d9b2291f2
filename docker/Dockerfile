# One image for every role: `docker run panelnav vehicle ...`, `... planner ...`, `... gs ...`,
# `... router`. The package is installed as a user installs it (not editable, no test extra) into
# a virtual environment, and runs as an unprivileged user.
#   docker build -f docker/Dockerfile -t panelnav .
# Where Docker Hub is not reachable, make a base image from Debian's packages first
# (docker/make-base-image.sh) and pass it: --build-arg BASE_IMAGE=panelnav-base:bookworm
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    MPLCONFIGDIR=/tmp/matplotlib \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

COPY pyproject.toml README.md /tmp/src/
COPY panelnav /tmp/src/panelnav
COPY planner /tmp/src/planner
COPY bridge /tmp/src/bridge
COPY sim_vehicle /tmp/src/sim_vehicle
COPY ground_station /tmp/src/ground_station
RUN python -m venv /opt/venv && /opt/venv/bin/python -m pip install --quiet /tmp/src && rm -rf /tmp/src

RUN useradd --create-home --uid 10001 --user-group panelnav
WORKDIR /opt/panelnav
COPY configs ./configs
USER panelnav
# compile the numba kernels once, into the image's cache (NUMBA_CACHE_DIR): a container then starts
# flying in seconds instead of compiling first (the same warm-up .ci/run does)
RUN panelnav fly configs/scenarios/paper-1.yaml --out /tmp/warm-up > /dev/null && rm -rf /tmp/warm-up

# healthy: the container's own panelnav process holds its place on the bus (its liveliness token;
# the router answers a session) — see `panelnav health --help`
HEALTHCHECK --interval=5s --timeout=10s --start-period=60s --retries=3 CMD ["panelnav", "health"]
ENTRYPOINT ["panelnav"]
CMD ["--help"]
