# Image for every rlqopt service in docker-compose.yml. torch is pinned in pyproject.toml.
#
# Two stages: the build stage has gcc for the proxy's optional C relay (server/proxy/_relay.c, see setup.py)
# and installs into a virtual environment; the final stage copies that environment and the source, with no
# compiler, and runs as an unprivileged user who can write /data only (the code stays root's).
FROM python:3.11-slim AS build
WORKDIR /app
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev && rm -rf /var/lib/apt/lists/*
RUN python -m venv /opt/rlqopt
ENV PATH=/opt/rlqopt/bin:$PATH
COPY pyproject.toml setup.py README.md ./
COPY server server
COPY optimizer optimizer
COPY cleaning cleaning
COPY connectors connectors
COPY workloads workloads
COPY rl rl
COPY sim sim
COPY bench bench
COPY sql sql
# rlqopt/ holds the namespace: symlinks to the folders above (docs/architecture.md, Packaging)
COPY rlqopt rlqopt
# Editable: the code finds sql/ (migrations, schemas, TPC-H templates) beside its packages, as in a checkout;
# `build_ext --inplace` leaves the C relay beside its Python module in /app, which the final stage copies.
RUN pip install --no-cache-dir -e '.[bench]' && python setup.py build_ext --inplace

FROM python:3.11-slim
RUN useradd --create-home --uid 10001 rlqopt && mkdir -p /data && chown rlqopt /data
COPY --from=build /opt/rlqopt /opt/rlqopt
COPY --from=build /app /app
WORKDIR /app
ENV PATH=/opt/rlqopt/bin:$PATH RLQOPT_DATA_DIR=/data RLQOPT_SHARED_DIR=/shared
USER rlqopt
ENTRYPOINT ["rlqopt"]
