"""Fixtures of the fault suite (see fault_helpers.py): a ``Lab`` per test on SQLite or on
PostgreSQL, and the reference: the same tiny run, never interrupted."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from fault_helpers import Lab, assert_done_with_budget, best_checkpoint, keys  # noqa: E402


@pytest.fixture(scope="session")
def torcs_ready() -> None:
    """Skip unless TORCS and the built torcslab robot are there (`make setup`)."""
    from torcs_lab.torcs import install
    from torcs_lab.torcs.errors import TorcsNotInstalled

    try:
        install.ensure_overlay()
    except TorcsNotInstalled as e:
        pytest.skip(f"needs TORCS and the robot: {e}")


@pytest.fixture
def lab(db_url: str, tmp_path: Path, torcs_ready: None) -> Lab:
    """A test's world on the parametrized database (SQLite, then PostgreSQL)."""
    return Lab(tmp_path, db_url)


@pytest.fixture
def sqlite_lab(tmp_path: Path, torcs_ready: None) -> Lab:
    return Lab(tmp_path, f"sqlite:///{tmp_path / 'results' / 'torcs-lab.db'}")


@pytest.fixture
def pg_lab(pg_url: str, tmp_path: Path, torcs_ready: None) -> Lab:
    return Lab(tmp_path, pg_url)


class Reference(list):
    """The reference episodes (as ``keys``), and ``best``: where its best checkpoint was
    taken (episode, smoothed return)."""

    best: tuple[int, float] = (0, 0.0)


@pytest.fixture(scope="session")
def reference(tmp_path_factory: pytest.TempPathFactory, torcs_ready: None) -> Reference:
    """The episodes of the fault suite's run when nothing goes wrong (TORCS and the CPU
    agent are deterministic: every resumed run must give exactly these)."""
    root = tmp_path_factory.mktemp("reference")
    ref = Lab(root, f"sqlite:///{root / 'results' / 'ref.db'}")
    res = ref.run()
    assert res.returncode == 0, res.stdout + res.stderr
    out = Reference(keys(assert_done_with_budget(ref.url)))
    out.best = best_checkpoint(ref.url)
    return out
