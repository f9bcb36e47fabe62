# Image for every rlqopt service in docker-compose.yml. torch is pinned in pyproject.toml.
FROM python:3.11-slim
WORKDIR /app
# gcc builds the proxy's C relay (server/proxy/_relay.c, see setup.py).
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev && rm -rf /var/lib/apt/lists/*
COPY pyproject.toml setup.py README.md ./
COPY server server
COPY optimizer optimizer
COPY cleaning cleaning
COPY connectors connectors
COPY workloads workloads
COPY rl rl
COPY sim sim
COPY sql sql
# Editable: the code finds sql/ (migrations, schemas, TPC-H templates) beside its packages, as in a checkout.
RUN pip install --no-cache-dir -e .
ENV RLQOPT_DATA_DIR=/data RLQOPT_SHARED_DIR=/shared
ENTRYPOINT ["rlqopt"]
