# Two commands do all the set-up: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
SF ?= 0.1

.PHONY: venv clients client-packages test lint typecheck imports pytest demo bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml setup.py server/proxy/_relay.c
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,bench,distributed]'
	touch $(STAMP)

# The real clients of the client matrix (tests/test_clients.py, bench/duckdb_backend.py). From Debian, only what is
# missing (apt runs only then): pgjdbc, a JDK to compile its test program, psql, pgbench (in the server package on
# Debian) and npm; node-postgres from npm into tests/clients/node, at the versions its package-lock.json pins.
NODE_MODULES := tests/clients/node/node_modules/.package-lock.json

clients: client-packages $(NODE_MODULES)

client-packages:
	@missing=""; \
	test -f /usr/share/java/postgresql.jar || missing="$$missing libpostgresql-jdbc-java"; \
	command -v javac >/dev/null 2>&1 || missing="$$missing default-jdk-headless"; \
	ls /usr/lib/postgresql/*/bin/psql >/dev/null 2>&1 || missing="$$missing postgresql-client"; \
	ls /usr/lib/postgresql/*/bin/pgbench >/dev/null 2>&1 || missing="$$missing postgresql"; \
	command -v npm >/dev/null 2>&1 || missing="$$missing npm"; \
	if [ -n "$$missing" ]; then \
	  echo "installing the client matrix's packages:$$missing"; \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $$missing; \
	fi

$(NODE_MODULES): tests/clients/node/package.json tests/clients/node/package-lock.json | client-packages
	cd tests/clients/node && npm ci --no-audit --no-fund

lint: venv
	$(BIN)/ruff check .

typecheck: venv
	$(BIN)/mypy

# The import directions of docs/architecture.md (contracts in .importlinter).
imports: venv
	$(BIN)/lint-imports

# pytest exits 5 when it collects no tests; that must fail, never pass as green. The suite runs on
# PYTEST_WORKERS processes (pytest-xdist), a test file per process at a time: each process has its own
# session databases, and the tests are mostly single-threaded (torch at 1 thread), so 2 workers use both cores.
PYTEST_WORKERS ?= 2
pytest: venv clients
	$(BIN)/pytest -q -n $(PYTEST_WORKERS) --dist loadfile; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing"; exit 1; fi; exit $$rc

test: lint typecheck imports pytest

# The main job on the embedded default: TPC-H in DuckDB, one query, then the HTTP service and the
# PG-wire proxy in the foreground (Ctrl-C stops them). The job queue lives in PostgreSQL (RLQOPT_PG_DSN).
# The proxy authenticates (SCRAM-SHA-256): serve makes a password for user postgres for this run and prints
# it in a `PGPASSWORD=... psql` line (RLQOPT_DUCK_USERS sets your own logins, RLQOPT_DUCK_TRUST=true trusts loopback).
demo: venv
	$(BIN)/rlqopt workload tpch-data --sf $(SF) --engine duckdb --database data/tpch.duckdb
	$(BIN)/rlqopt query --backend duckdb --database data/tpch.duckdb \
	  "SELECT n_name, round(sum(l_extendedprice * (1 - l_discount)), 2) AS revenue \
	   FROM customer, orders, lineitem, supplier, nation, region \
	   WHERE c_custkey = o_custkey AND l_orderkey = o_orderkey AND l_suppkey = s_suppkey \
	     AND c_nationkey = s_nationkey AND s_nationkey = n_nationkey AND n_regionkey = r_regionkey \
	     AND r_name = 'ASIA' AND o_orderdate >= DATE '1994-01-01' AND o_orderdate < DATE '1995-01-01' \
	   GROUP BY n_name ORDER BY revenue DESC"
	$(BIN)/rlqopt serve --backend duckdb --database data/tpch.duckdb

# Every report under docs/results/, each from its own script with its defaults, or with the arguments its committed
# report was made with where those differ (README "Benchmarks and reports"). Hours on 2 cores; the PostgreSQL parts
# (scale_out's training round among them) need RLQOPT_PG_DSN's server, and PgBouncer comes from apt-get. scale_out
# runs on Ray (the [distributed] extra); its part (a) did not finish in 33 minutes on the shared 2-core machine.
bench: venv
	test -f data/imdb-sf0.01.duckdb || $(BIN)/rlqopt workload imdb-synth --sf 0.01 --database data/imdb-sf0.01.duckdb
	test -f data/learned-tpch-sf0.01.duckdb || \
	  $(BIN)/rlqopt workload tpch-data --sf 0.01 --engine duckdb --database data/learned-tpch-sf0.01.duckdb
	$(BIN)/python -m rlqopt.bench.architecture
	$(BIN)/python -m rlqopt.bench.workloads
	$(BIN)/python -m rlqopt.bench.plans
	$(BIN)/python -m rlqopt.bench.learned --database data/imdb-sf0.01.duckdb
	$(BIN)/python -m rlqopt.bench.learned --database data/imdb-sf0.01.duckdb --cost-models cm1,cm2,cm3 --parts a \
	  --thesis-features --out docs/results/learned-thesis-features
	$(BIN)/python -m rlqopt.bench.learned_tpch --database data/learned-tpch-sf0.01.duckdb
	$(BIN)/python -m rlqopt.bench.proxy
	$(BIN)/python -m rlqopt.bench.duckdb_backend
	$(BIN)/python -m rlqopt.bench.latency_workload --time-budget 120 --random-orders 1 --passes 3 --tpch-sf 0.1 --last-samples 5
	$(BIN)/python -m rlqopt.bench.cleaning_hospital
	$(BIN)/python -m rlqopt.bench.cleaning
	$(BIN)/python -m rlqopt.bench.cleaning_benchmarks
	$(BIN)/python -m rlqopt.bench.cleaning_benchmarks --cases hospital,adult,generated --rows 1000 \
	  --tables hospital-clean,tpch-customer,tpch-part,tpch-supplier,imdb-title --mixes fd+typo,format+missing,all \
	  --labels 20 --labels-cases adult --timeout 900 --no-baran --out docs/results/cleaning-no-baran
	$(BIN)/python -m rlqopt.bench.scale_out --part a b c --rows 1000000 --error-rate 0.00005 --queries 6
	$(BIN)/python -m rlqopt.bench.scale_out --part d --report scale-out-large
	$(BIN)/python -m rlqopt.bench.sim_cloth
	$(BIN)/python -m rlqopt.bench.sim_ddo
	$(BIN)/python -m rlqopt.bench.sim_ddo_probe
	$(BIN)/python -m rlqopt.bench.sim_swirl

clean:
	rm -rf $(VENV) data/*.duckdb
