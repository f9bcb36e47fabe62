"""What an installed wheel needs that a checkout has for free: its assets as package data, and data defaults
outside site-packages. `.ci/wheel_smoke.sh` checks the same on a real wheel in a fresh venv."""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path

import pytest

from rlqopt.connectors.base import ConfigError
from rlqopt.connectors.settings import REPO_ROOT, Settings, checkout_root, default_data_dir, default_shared_dir
from rlqopt.server.jobs.migrate import MIGRATIONS_DIR, load_migrations, migrate
from rlqopt.workloads.imdb.harvest import FILTERS_FILE
from rlqopt.workloads.job.splits import SPLITS_FILE
from rlqopt.workloads.tpch.queries import QUERY_DIR

SETUPTOOLS = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
PACKAGE_DATA: dict[str, list[str]] = SETUPTOOLS["package-data"]
# The top-level folders, each linked into the rlqopt namespace (`rlqopt/<name> -> ../<name>`).
TOP_LEVEL = {p.name for p in (REPO_ROOT / "rlqopt").iterdir() if p.is_symlink()}


def _pyproject(root: Path, name: str) -> Path:
    root.mkdir(parents=True)
    (root / "pyproject.toml").write_text(f'[project]\nname = "{name}"\n')
    return root


def test_a_checkout_keeps_its_data_in_its_own_data_folder(tmp_path: Path) -> None:
    checkout = _pyproject(tmp_path / "rlqopt", "rlqopt")
    assert checkout_root(checkout) == checkout
    assert default_data_dir(checkout) == checkout / "data"
    assert default_shared_dir(checkout) == tmp_path / "shared"


@pytest.mark.parametrize("foreign", [False, True], ids=["bare", "another-project's-pyproject"])
def test_an_installed_wheel_keeps_its_data_in_the_user_data_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, foreign: bool
) -> None:
    site = _pyproject(tmp_path / "site-packages", "something-else") if foreign else tmp_path / "site-packages"
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert checkout_root(site) is None
    assert default_data_dir(site) == tmp_path / "xdg" / "rlqopt"
    assert default_shared_dir(site) == tmp_path / "xdg" / "rlqopt" / "shared"


def test_these_tests_run_from_a_checkout_whose_data_stays_where_make_demo_puts_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for name in ("DATA_DIR", "MODELS_DIR", "DUCKDB_PATH"):
        monkeypatch.delenv(f"RLQOPT_{name}", raising=False)
    settings = Settings(_env_file=None)
    assert checkout_root() == REPO_ROOT
    assert settings.data_dir == REPO_ROOT / "data"
    assert settings.models_dir == REPO_ROOT / "data" / "models"
    assert settings.duckdb_path == REPO_ROOT / "data" / "tpch.duckdb"


def _no_path_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("DATA_DIR", "MODELS_DIR", "DUCKDB_PATH"):
        monkeypatch.delenv(f"RLQOPT_{name}", raising=False)


def test_models_and_the_duckdb_file_follow_a_data_dir_set_in_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _no_path_env(monkeypatch)
    monkeypatch.setenv("RLQOPT_DATA_DIR", str(tmp_path / "srv"))
    settings = Settings(_env_file=None)
    assert settings.data_dir == tmp_path / "srv"
    assert settings.models_dir == tmp_path / "srv" / "models"
    assert settings.duckdb_path == tmp_path / "srv" / "tpch.duckdb"


def test_models_and_the_duckdb_file_follow_a_data_dir_given_as_an_argument(monkeypatch: pytest.MonkeyPatch) -> None:
    _no_path_env(monkeypatch)
    settings = Settings(_env_file=None, data_dir=Path("/data"))
    assert (settings.models_dir, settings.duckdb_path) == (Path("/data/models"), Path("/data/tpch.duckdb"))


def test_models_dir_and_duckdb_path_set_explicitly_win_over_data_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _no_path_env(monkeypatch)
    monkeypatch.setenv("RLQOPT_DATA_DIR", str(tmp_path / "srv"))
    monkeypatch.setenv("RLQOPT_MODELS_DIR", str(tmp_path / "models-elsewhere"))
    monkeypatch.setenv("RLQOPT_DUCKDB_PATH", str(tmp_path / "db" / "mine.duckdb"))
    settings = Settings(_env_file=None)
    assert settings.models_dir == tmp_path / "models-elsewhere"
    assert settings.duckdb_path == tmp_path / "db" / "mine.duckdb"
    only_one = Settings(_env_file=None, data_dir=tmp_path / "a", duckdb_path=tmp_path / "b.duckdb")
    assert only_one.duckdb_path == tmp_path / "b.duckdb"
    assert only_one.models_dir == tmp_path / "models-elsewhere"  # the environment's, still


def test_an_env_file_data_dir_is_followed_too(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _no_path_env(monkeypatch)
    env_file = tmp_path / ".env"
    env_file.write_text(f"RLQOPT_DATA_DIR={tmp_path / 'from-file'}\n")
    settings = Settings(_env_file=env_file)
    assert settings.models_dir == tmp_path / "from-file" / "models"
    assert settings.duckdb_path == tmp_path / "from-file" / "tpch.duckdb"


def test_migrations_that_are_not_there_are_an_error_not_nothing_to_apply(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no migrations"):
        load_migrations(tmp_path)
    with pytest.raises(ConfigError, match="no migrations"):
        load_migrations(tmp_path / "missing")
    # before any connection is tried: the DSN is never used
    with pytest.raises(ConfigError, match="no migrations"):
        migrate("postgresql://nobody@127.0.0.1:1/none", tmp_path)


def test_the_assets_resolve_to_the_tree_the_code_was_imported_from() -> None:
    """Read through importlib.resources, they are this checkout's files (in a wheel: site-packages' copies)."""
    assert Path(str(MIGRATIONS_DIR)).resolve() == REPO_ROOT / "sql" / "migrations"
    assert [f"{m.version:04d}_{m.name}.sql" for m in load_migrations()] == sorted(
        p.name for p in (REPO_ROOT / "sql" / "migrations").glob("*.sql")
    )
    assert sorted(f.name for f in QUERY_DIR.iterdir()) == [f"{n:02d}.sql" for n in range(1, 23)]
    assert Path(str(SPLITS_FILE)).resolve() == REPO_ROOT / "workloads" / "job" / "splits.json"
    assert Path(str(FILTERS_FILE)).resolve() == REPO_ROOT / "workloads" / "imdb" / "job_filters.json"


def test_every_asset_in_a_package_is_declared_package_data() -> None:
    """A new asset the code reads but pyproject does not ship would work in the checkout and fail in a wheel."""
    listed = subprocess.run(["git", "ls-files"], cwd=REPO_ROOT, capture_output=True, text=True, check=True)
    # code ships by itself: modules, the relay's stub (setuptools ships .pyi) and its C source (built, not read)
    assets = {
        REPO_ROOT / f
        for f in listed.stdout.split()
        if f.split("/")[0] in TOP_LEVEL and not f.endswith((".py", ".pyi", ".c"))
    }
    shipped = {
        path
        for package, patterns in PACKAGE_DATA.items()
        for pattern in patterns
        for path in (REPO_ROOT / package.replace(".", "/")).resolve().glob(pattern)
    }
    assert assets, "no assets found: the listing is wrong"
    assert assets <= shipped, sorted(str(p.relative_to(REPO_ROOT)) for p in assets - shipped)


def test_the_packages_install_under_one_rlqopt_namespace() -> None:
    """Every top-level package folder is linked into `rlqopt/`, and setuptools packages `rlqopt` alone: a new
    top-level package without its link would import in a checkout under its bare name and miss the wheel."""
    packages = {p.parent.name for p in REPO_ROOT.glob("*/__init__.py")} - {"rlqopt", "tests"}
    links = {p.name: p.readlink().as_posix() for p in (REPO_ROOT / "rlqopt").iterdir() if p.is_symlink()}
    assert links == {name: f"../{name}" for name in packages}
    assert SETUPTOOLS["packages"]["find"]["include"] == ["rlqopt", "rlqopt.*"]
    assert all(key.startswith("rlqopt.") for key in PACKAGE_DATA)
