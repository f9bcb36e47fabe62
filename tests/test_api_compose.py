"""docker-compose.yml stays consistent with the CLI: every rlqopt service's command parses as a real command."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import typer
import yaml

from rlqopt.connectors.settings import REPO_ROOT
from rlqopt.server.cli import app

COMPOSE = REPO_ROOT / "docker-compose.yml"


def _rlqopt_services() -> dict[str, list[str]]:
    """Services built from this repo's Dockerfile, whose entrypoint is `rlqopt`."""
    services = yaml.safe_load(Path(COMPOSE).read_text())["services"]
    return {name: svc["command"] for name, svc in services.items() if svc.get("build") == "."}


def _parse(args: list[str]) -> Any:
    """Parse and type-convert `rlqopt <args>` the way the CLI would, without running the command.

    Typer vendors its click, so commands are used through their click-style methods rather than click's
    types. Sub-groups (``workload tpch-data``) are descended into; the leaf command's context is returned.
    """
    command: Any = typer.main.get_command(app)
    ctx = command.make_context("rlqopt", list(args))
    while hasattr(command, "resolve_command"):
        name, command, rest = command.resolve_command(ctx, [*ctx._protected_args, *ctx.args])
        assert command is not None, f"unknown command {name!r}"
        ctx = command.make_context(name or "", rest, parent=ctx)
    return ctx


def test_compose_runs_the_services_the_issue_asks_for() -> None:
    services = yaml.safe_load(COMPOSE.read_text())["services"]
    assert {"postgres", "api", "proxy", "worker"} <= set(services)
    commands = {name: command[0] for name, command in _rlqopt_services().items()}
    assert commands["api"] == "serve" and commands["proxy"] == "proxy" and commands["worker"] == "worker"
    # One process per concern in compose: the api service must not also start a worker or a proxy.
    assert {"--no-worker", "--no-proxy"} <= set(_rlqopt_services()["api"])
    # The compose proxy plans with the active model, the one POST /v1/models/{id}/activate picked.
    proxy = _parse(_rlqopt_services()["proxy"])
    assert proxy.params["model"] == "active"


@pytest.mark.parametrize("service", sorted(_rlqopt_services()))
def test_every_command_is_a_real_cli_invocation(service: str) -> None:
    command = _rlqopt_services()[service]
    assert isinstance(command, list) and all(isinstance(a, str) for a in command), "use the exec (list) form"
    ctx = _parse(command)
    assert ctx.command.name in command


@pytest.mark.parametrize(
    "args",
    [["serve", "--no-such-option"], ["serve", "--port", "eighty"], ["worker", "--heartbeat"], ["no-such-command"]],
)
def test_the_checker_rejects_what_the_cli_would(args: list[str]) -> None:
    with pytest.raises(Exception) as info:
        _parse(args)
    assert (
        "Usage" in type(info.value).__name__
        or "Option" in type(info.value).__name__
        or "Parameter" in type(info.value).__name__
    )


def test_postgres_needs_a_password_and_nothing_is_published_beyond_loopback() -> None:
    services = yaml.safe_load(COMPOSE.read_text())["services"]
    postgres = services["postgres"]
    assert "POSTGRES_HOST_AUTH_METHOD" not in postgres["environment"]  # no trust auth
    password = postgres["environment"]["POSTGRES_PASSWORD"]
    assert password.startswith("${POSTGRES_PASSWORD:?")  # from the environment, required
    assert "ports" not in postgres
    for name in _rlqopt_services():  # every client of it gets the password through libpq, not a DSN
        assert services[name]["environment"]["PGPASSWORD"] == password, name
    published = [p for svc in services.values() for p in svc.get("ports", [])]
    assert published and all(str(p).startswith("127.0.0.1:") for p in published)


def test_the_long_running_services_have_healthchecks() -> None:
    services = yaml.safe_load(COMPOSE.read_text())["services"]
    for name in ("postgres", "api", "proxy"):
        assert services[name]["healthcheck"]["test"][0] == "CMD", name


def test_the_image_runs_without_a_compiler_as_an_unprivileged_user() -> None:
    stages = (REPO_ROOT / "Dockerfile").read_text().split("\nFROM ")
    assert len(stages) >= 2, "a build stage and a final stage"
    final = stages[-1]
    assert "gcc" not in final and "apt-get" not in final
    users = [line.split()[1] for line in final.splitlines() if line.startswith("USER ")]
    assert users and users[-1] not in {"root", "0"}
    assert not any(line.startswith("COPY") and "--chown" in line and "/app" in line for line in final.splitlines())
    assert "COPY bench bench" in stages[-2]  # `rlqopt bench` works in the image
    ignored = (REPO_ROOT / ".dockerignore").read_text().split()
    assert {".git", ".venv", "data"} <= set(ignored)
