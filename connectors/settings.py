"""All of rlqopt's configuration, read once from the environment (prefix ``RLQOPT_``).

Kept in the bottom layer so every package can read the same settings without
importing the server.

Where data and models go by default depends on how rlqopt is installed: in a source checkout (a
development install) under ``<checkout>/data``, so ``make demo``, the tests and the benches share it
whatever the working directory; in an installed wheel under the user data directory
(``platformdirs.user_data_dir("rlqopt")``, e.g. ``~/.local/share/rlqopt``), never inside site-packages.
``RLQOPT_DATA_DIR`` moves them: the models directory and the DuckDB file follow it unless set themselves
(``RLQOPT_MODELS_DIR``, ``RLQOPT_DUCKDB_PATH``).
"""

from __future__ import annotations

import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import platformdirs
from pydantic import AliasChoices, Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

import rlqopt

# The folder the rlqopt package was imported from: the checkout in a development install, site-packages in a
# wheel. Only `checkout_root` decides what it is. Found from `rlqopt/__init__.py`, a real file in both, where
# this module's own path in a checkout runs through the symlink `rlqopt/connectors -> ../connectors`.
REPO_ROOT = Path(rlqopt.__file__).resolve().parent.parent


def checkout_root(package_root: Path = REPO_ROOT) -> Path | None:
    """`package_root` when it is rlqopt's source checkout (its pyproject.toml builds rlqopt), else None."""
    try:
        project = tomllib.loads((package_root / "pyproject.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return None
    return package_root if project.get("project", {}).get("name") == "rlqopt" else None


def default_data_dir(package_root: Path = REPO_ROOT) -> Path:
    """``<checkout>/data`` in a checkout; the user data directory in an installed wheel."""
    checkout = checkout_root(package_root)
    return checkout / "data" if checkout is not None else Path(platformdirs.user_data_dir("rlqopt"))


def default_shared_dir(package_root: Path = REPO_ROOT) -> Path:
    """The checkout's sibling ``shared/`` (JOB queries, datasets), or ``shared/`` in the user data directory."""
    checkout = checkout_root(package_root)
    return checkout.parent / "shared" if checkout is not None else default_data_dir(package_root) / "shared"


_DATA_DIR = default_data_dir()
MODELS_DIR_NAME = "models"  # models_dir's default, under data_dir
DUCKDB_FILE_NAME = "tpch.duckdb"  # duckdb_path's default, under data_dir (what `make demo` builds)


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RLQOPT_", env_file=".env", extra="ignore")

    backend: Literal["postgres", "duckdb"] = "duckdb"
    pg_dsn: str = "postgresql://postgres@127.0.0.1:5432/postgres"
    pg_pool_max: int = Field(8, ge=1)
    duckdb_path: Path = _DATA_DIR / DUCKDB_FILE_NAME  # follows data_dir when not set (_follow_data_dir)
    data_dir: Path = _DATA_DIR
    shared_dir: Path = default_shared_dir()
    connect_timeout_s: float = Field(5.0, gt=0)
    # Every connector call is cancelled after this long unless the call sets its own limit; a client
    # that dies mid-query then leaves its statement running on the server for at most this long.
    statement_timeout_s: float = Field(300.0, gt=0)
    # How often the optimizer's catalog asks the engine (one catalog query, never a scan) whether a
    # table changed since its statistics were read.
    stats_refresh_s: float = Field(5.0, ge=0)
    # Threads for torch and for numpy's BLAS in training and planning (rl.configure_*_threads says why 1).
    torch_threads: int = Field(1, ge=1)
    blas_threads: int = Field(1, ge=1)
    # HTTP API and its durable job queue (server/api, server/jobs).
    api_token: str = ""  # bearer token; `rlqopt serve` generates and prints one when empty
    api_host: str = "127.0.0.1"
    api_port: int = Field(8080, ge=1, le=65535)
    api_max_body_bytes: int = Field(1_000_000, ge=1024)
    jobs_dsn: str = ""  # PostgreSQL holding the job tables; empty means pg_dsn
    jobs_heartbeat_s: float = Field(1.0, gt=0)
    jobs_stale_after_s: float = Field(30.0, gt=0)
    jobs_max_attempts: int = Field(2, ge=1)
    models_dir: Path = _DATA_DIR / MODELS_DIR_NAME  # follows data_dir when not set (_follow_data_dir)
    # Serving (server/proxy): which model plans ("" the classical enumerator, "active" the job store's active
    # model, a model id or a model directory), the guard that picks each template's arm by measured latency,
    # and the opt-in capture of the statements clients run.
    proxy_model: str = ""
    guard: bool = True
    guard_explore_share: float = Field(0.05, ge=0, le=1)
    capture: bool = False
    capture_sample: float = Field(0.1, ge=0, le=1)
    # The embedded DuckDB backend's logins (server/proxy/duckdb/auth.py): "user:secret,..." where a secret is a
    # password or a PostgreSQL SCRAM verifier (SCRAM-SHA-256$<iterations>:<salt>$<StoredKey>:<ServerKey>).
    # Empty: `rlqopt proxy`/`serve` generate a password for user postgres and print it. `duck_trust` lets
    # anyone in without a password, and only on a loopback address. `duck_external_access` lets clients
    # read and write the host's files and install extensions through SQL (off: DuckDB refuses them).
    duck_users: SecretStr = SecretStr("")
    duck_trust: bool = False
    duck_external_access: bool = False
    # Scale-out on Ray (connectors/scaleout/, docs/scale-out.md): an address joins that Ray cluster (Ray's own
    # RAY_ADDRESS is read too); empty starts a local instance sized to the job's workers. Jobs with fewer rows than
    # `parallel_min_rows` search serially: below it Ray's start and per-task costs outweigh what two
    # workers save (docs/results/scale-out.md measures both). A parallel search probes in-process first (16
    # blocks or 5 s); if the blocks' own searches were under `parallel_min_share` of the elapsed time (the rest
    # is the coordinator's: applying programs to the table, partitioning), it stays in-process and never starts
    # Ray: workers could save little, and their shipping costs more (0: Ray from the start).
    # `replica_dsns` lists PostgreSQL databases holding the same data, one executor actor each, for latency
    # training rounds.
    ray_address: str = Field("", validation_alias=AliasChoices("RLQOPT_RAY_ADDRESS", "RAY_ADDRESS"))
    parallel_workers: int = Field(0, ge=0)
    parallel_min_rows: int = Field(20_000, ge=0)
    parallel_min_share: float = Field(0.2, ge=0.0, le=1.0)
    parallel_task_retries: int = Field(3, ge=0)
    replica_dsns: str = ""

    @model_validator(mode="before")
    @classmethod
    def _follow_data_dir(cls, data: Any) -> Any:
        """A data_dir that is set (environment, .env or argument) moves models_dir and duckdb_path with it,
        unless they are set too. The sources arrive here merged, keyed by field name."""
        if not isinstance(data, dict) or data.get("data_dir") is None:
            return data
        data_dir = Path(data["data_dir"])
        return {"models_dir": data_dir / MODELS_DIR_NAME, "duckdb_path": data_dir / DUCKDB_FILE_NAME, **data}

    @property
    def job_dir(self) -> Path:
        return self.shared_dir / "workloads" / "job"

    @property
    def hospital_dir(self) -> Path:
        return self.shared_dir / "datasets" / "hospital"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
