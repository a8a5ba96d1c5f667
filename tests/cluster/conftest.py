"""A real Ray on this machine for the cluster tests, loopback only.

- ``ray_env`` (session): the environment every Ray process of the tests gets, set in
  this process before Ray is first imported (Ray reads it then): loopback addresses
  (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, see /work/shared/ray-notes.md), token
  authentication with a token in the environment only (nothing under the home folder),
  Ray's temporary folder (``RAY_TMPDIR``) in a fresh short folder removed afterwards, no
  usage statistics, and a tag (``CLUSTER_TAG``) by which every process started for the
  tests (Ray's, the drivers', torcs-bin) is found, to check that none is left.
- ``ray_cluster``: a factory of multi-node clusters in this process (Ray's own test
  utility, ``ray.cluster_utils.Cluster``): a head that takes no runs (no CPU, no
  ``torcs`` resource) and N worker nodes with ``torcs`` and one CPU each; nodes inherit
  this process's environment when they start. Shut down at the end of the test.
- ``cli``: ``torcs-lab ...`` as a user runs it, in a subprocess with that environment.

Ray missing: the tests are skipped saying why; under CI (``$CI``) that is a failure.
"""

from __future__ import annotations

import importlib.util
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from cluster_helpers import TAG, Cli, add_worker, assert_nothing_left


@pytest.fixture(scope="session")
def ray_env() -> Iterator[dict[str, str]]:
    if importlib.util.find_spec("ray") is None:
        reason = "Ray is not installed: pip install -e '.[ray]' (make setup does)"
        if os.environ.get("CI"):
            pytest.fail(f"the cluster tests cannot run in CI: {reason}", pytrace=False)
        pytest.skip(reason)
    token = Path.home() / ".ray" / "auth_token"
    had_token = token.exists()
    tmp = tempfile.mkdtemp(prefix="tlray-", dir="/tmp")  # short: Ray's socket paths
    env = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_MODE": "token",
           "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_TMPDIR": tmp,
           "RAY_USAGE_STATS_ENABLED": "0", "CLUSTER_TAG": TAG,
           "TORCS_LAB_HEARTBEAT_S": "1", "PYTHONWARNINGS": "ignore", "COLUMNS": "250"}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield dict(os.environ)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(tmp, ignore_errors=True)
        assert had_token or not token.exists(), f"a test left Ray's auth token in {token}"


@pytest.fixture
def ray_cluster(ray_env: dict[str, str]) -> Iterator[Callable[..., Any]]:
    clusters: list[Any] = []
    saved = dict(os.environ)

    def make(workers: int = 2, cpus: int = 1, **env: str) -> Any:
        from ray.cluster_utils import Cluster

        os.environ.update(env)  # the nodes' processes (and their tasks) inherit it
        c = Cluster(initialize_head=True, head_node_args={
            "num_cpus": 0, "include_dashboard": False, "node_ip_address": "127.0.0.1"})
        clusters.append(c)
        for _ in range(workers):
            add_worker(c, cpus)
        c.wait_for_nodes()
        return c

    yield make
    for c in clusters:
        c.shutdown()
    os.environ.clear()
    os.environ.update(saved)
    assert_nothing_left()


@pytest.fixture
def cli(ray_env: dict[str, str], tmp_path: Path) -> Cli:
    env = {k: v for k, v in ray_env.items()
           if k not in ("TORCS_LAB_DB", "TORCS_LAB_TRAINER", "TORCS_LAB_STALE_S")}
    env["TORCS_LAB_RESULTS"] = str(tmp_path / "results")
    return Cli(tmp_path, env)
