# PostgreSQL plus rlqopt's services. Every `command:` is an `rlqopt` CLI invocation
# (the image's entrypoint), so compose and the CLI cannot drift apart.
#
# PostgreSQL takes its password from the environment (POSTGRES_PASSWORD, required) and is not published:
# only the services here reach it, through libpq's PGPASSWORD. The API and the proxy are published on the
# host's loopback only; put a reverse proxy or a firewall rule in front before opening them wider.
x-pg-client: &pg-client
  PGPASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD to the database password}

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD to the database password}
    # not published; to reach it from the host add: ports: ["127.0.0.1:5432:5432"]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "postgres"]
      interval: 2s
      retries: 30
    volumes: ["pgdata:/var/lib/postgresql/data"]

  tpch-load:
    build: .
    command: ["workload", "tpch-data", "--sf", "0.1", "--engine", "postgres",
              "--dsn", "postgresql://postgres@postgres:5432/postgres"]
    environment:
      <<: *pg-client
      RLQOPT_PG_DSN: postgresql://postgres@postgres:5432/postgres
    depends_on:
      postgres: {condition: service_healthy}
    volumes: ["rlqopt-data:/data", "../shared:/shared:ro"]

  # The job tables' migrations; api and worker also apply them at start-up, this makes the order explicit.
  migrate:
    build: .
    command: ["migrate", "--jobs-dsn", "postgresql://postgres@postgres:5432/postgres"]
    environment: *pg-client
    depends_on:
      postgres: {condition: service_healthy}

  api:
    build: .
    command: ["serve", "--backend", "postgres", "--dsn", "postgresql://postgres@postgres:5432/postgres",
              "--host", "0.0.0.0", "--port", "8080", "--no-worker", "--no-proxy"]
    environment:
      <<: *pg-client
      RLQOPT_API_TOKEN: ${RLQOPT_API_TOKEN:?set RLQOPT_API_TOKEN to the bearer token clients must send}
      RLQOPT_MODELS_DIR: /data/models
    ports: ["127.0.0.1:8080:8080"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz')"]
      interval: 5s
      retries: 20
    depends_on:
      migrate: {condition: service_completed_successfully}
    volumes: ["rlqopt-data:/data", "../shared:/shared:ro"]

  # Clients connect here instead of to postgres: PGPASSWORD=... psql -h localhost -p 6432 -U postgres
  # It plans with the active model (POST /v1/models/{id}/activate), following activations, and keeps the guard's
  # per-template latencies in the job tables, so a restart does not forget which plans won.
  proxy:
    build: .
    command: ["proxy", "--backend", "postgres", "--dsn", "postgresql://postgres@postgres:5432/postgres",
              "--host", "0.0.0.0", "--port", "6432", "--model", "active"]
    environment:
      <<: *pg-client
      RLQOPT_MODELS_DIR: /data/models
    ports: ["127.0.0.1:6432:6432"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 6432), 2).close()"]
      interval: 5s
      retries: 20
    depends_on:
      migrate: {condition: service_completed_successfully}
    volumes: ["rlqopt-data:/data"]

  worker:
    build: .
    command: ["worker", "--backend", "postgres", "--dsn", "postgresql://postgres@postgres:5432/postgres"]
    environment:
      <<: *pg-client
      RLQOPT_MODELS_DIR: /data/models
    depends_on:
      migrate: {condition: service_completed_successfully}
    volumes: ["rlqopt-data:/data", "../shared:/shared:ro"]

volumes:
  pgdata:
  rlqopt-data:
