# PostgreSQL plus rlqopt's services. Every `command:` is an `rlqopt` CLI invocation
# (the image's entrypoint), so compose and the CLI cannot drift apart.
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_HOST_AUTH_METHOD: trust
    ports: ["5432:5432"]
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
      RLQOPT_PG_DSN: postgresql://postgres@postgres:5432/postgres
    depends_on:
      postgres: {condition: service_healthy}
    volumes: ["rlqopt-data:/data", "../shared:/shared:ro"]

volumes:
  pgdata:
  rlqopt-data:
