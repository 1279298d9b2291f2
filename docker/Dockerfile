# One image for every role: `docker run panelnav vehicle ...`, `... planner ...`, `... gs ...`.
# The install steps are the ones .ci/run uses (tests/test_docker_files.py checks it).
FROM python:3.11-slim
WORKDIR /opt/panelnav
COPY pyproject.toml README.md ./
COPY panelnav ./panelnav
COPY planner ./planner
COPY bridge ./bridge
COPY sim_vehicle ./sim_vehicle
COPY ground_station ./ground_station
COPY configs ./configs
RUN python -m pip install --quiet --upgrade pip
RUN python -m pip install --quiet -e '.[test]'
ENV NUMBA_CACHE_DIR=/tmp/numba-cache
ENTRYPOINT ["panelnav"]
CMD ["--help"]
