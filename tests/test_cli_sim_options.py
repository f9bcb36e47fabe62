"""`rlqopt sim ddo|swirl` are wired into the command line and run end to end."""

from __future__ import annotations

from typer.testing import CliRunner

from rlqopt.server.cli import app


def test_sim_group_lists_its_commands() -> None:
    result = CliRunner().invoke(app, ["sim", "--help"])
    assert result.exit_code == 0
    assert "ddo" in result.output and "swirl" in result.output


def test_sim_swirl_clones_the_parking_demonstrator() -> None:
    result = CliRunner().invoke(
        app, ["sim", "swirl", "--method", "bc", "--demonstrations", "2", "--eval-episodes", "3"]
    )
    assert result.exit_code == 0, result.output
    assert "BC with 2 demonstrations: success" in result.output
