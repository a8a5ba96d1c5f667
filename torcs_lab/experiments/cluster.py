"""Connecting to Ray: a local Ray on this machine (loopback only), or an existing cluster.

Ray is an optional extra (``pip install -e '.[ray]'``; ``make setup`` installs it) and
is imported only here and in the Ray executor, when ``--executor ray`` is used.

- Without an address, ``connect`` starts a local Ray for this command (stopped at the
  end) that binds 127.0.0.1 and nothing else: on Linux Ray replaces 127.0.0.1 by the
  machine's network address unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` is set for
  the driver and every Ray process it starts (``loopback_env``). Token authentication
  is on, with a random token for this Ray only, passed to its processes in the
  environment (nothing is written under the home folder). No dashboard unless asked.
- With an address (``HOST:PORT`` of a head started with ``ray start --head``, or
  ``auto``), the command joins that cluster as a driver; a loopback address gets the
  loopback environment too.

Nodes that can train runs advertise the custom resource ``torcs`` (``ray start
--resources '{"torcs": 1}'`` on a node where ``make setup`` installed TORCS); every run
asks for ``RUN_TORCS_UNITS`` of it besides its CPUs, so nodes without TORCS take none.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
from dataclasses import dataclass, field
from typing import Any

TORCS_RESOURCE = "torcs"
RUN_TORCS_UNITS = 0.001  # a node with {"torcs": 1} takes up to 1000 runs (its CPUs decide)
LOOPBACK = "127.0.0.1"
ENV_LOOPBACK = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024  # runs pass tiny objects; Ray's default is 30 % of RAM


class ClusterError(RuntimeError):
    """Ray is missing, unreachable or unusable for this command; one line for the user."""


def require_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ClusterError(
            "--executor ray needs Ray, which is not installed: pip install -e '.[ray]' "
            "(make setup installs it)") from None
    return ray


def is_loopback_address(address: str | None) -> bool:
    if not address:
        return True
    host = address.split("://")[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


def loopback_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment that keeps a Ray on one machine on 127.0.0.1 (set in ``env``,
    default ``os.environ``, and returned): loopback addresses, no usage statistics, token
    authentication with a token of its own unless one is given."""
    env = os.environ if env is None else env
    env[ENV_LOOPBACK] = "0"
    env.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if "RAY_AUTH_MODE" not in env:
        env["RAY_AUTH_MODE"] = "token"
    if env.get("RAY_AUTH_MODE") == "token" and not env.get("RAY_AUTH_TOKEN"):
        env["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    return dict(env)


@dataclass(frozen=True)
class NodeInfo:
    node_id: str
    address: str
    cpus: float
    gpus: float
    torcs: bool  # advertises the `torcs` resource: takes runs

    @property
    def short(self) -> str:
        return self.node_id[:8]


@dataclass
class Cluster:
    """The Ray this command uses: ``address`` (None: started here), its live nodes."""

    address: str | None
    started_here: bool
    driver_node: str = ""
    nodes: list[NodeInfo] = field(default_factory=list)
    dashboard: bool = False

    @property
    def torcs_nodes(self) -> list[NodeInfo]:
        return [n for n in self.nodes if n.torcs]

    def describe(self) -> str:
        cpus = sum(n.cpus for n in self.torcs_nodes)
        if self.started_here:
            dash = f"dashboard on {LOOPBACK}:8265" if self.dashboard else "no dashboard"
            return f"started a local Ray on {LOOPBACK} ({cpus:g} CPUs for runs; {dash})"
        return (f"joined the Ray cluster at {self.address}: {len(self.nodes)} node(s), "
                f"{len(self.torcs_nodes)} with TORCS (resource '{TORCS_RESOURCE}'), "
                f"{cpus:g} CPUs for runs")

    def refresh(self) -> None:
        self.nodes = live_nodes()


def live_nodes() -> list[NodeInfo]:
    ray = require_ray()
    out = []
    for n in ray.nodes():
        if not n.get("Alive"):
            continue
        res = n.get("Resources", {})
        out.append(NodeInfo(n["NodeID"], n.get("NodeManagerAddress", ""),
                            float(res.get("CPU", 0)), float(res.get("GPU", 0)),
                            float(res.get(TORCS_RESOURCE, 0)) > 0))
    return out


def connect(address: str | None = None, *, dashboard: bool = False,
            num_cpus: int | None = None, num_gpus: int | None = None) -> Cluster:
    """Start a local Ray (``address`` None) or join the cluster at ``address``."""
    if is_loopback_address(address):
        loopback_env()  # before Ray is imported: it reads the token from the environment
    ray = require_ray()
    kwargs: dict[str, Any] = dict(include_dashboard=dashboard, log_to_driver=False,
                                  logging_level=logging.WARNING, configure_logging=True,
                                  ignore_reinit_error=False)
    if address is None:
        kwargs.update(address="local", num_cpus=num_cpus or os.cpu_count() or 1,
                      resources={TORCS_RESOURCE: 1.0}, _node_ip_address=LOOPBACK,
                      object_store_memory=LOCAL_OBJECT_STORE_BYTES)
        if num_gpus is not None:
            kwargs["num_gpus"] = num_gpus
        if dashboard:
            kwargs["dashboard_host"] = LOOPBACK
    else:
        kwargs["address"] = address
    try:
        ray.init(**kwargs)
    except Exception as e:  # noqa: BLE001 - ConnectionError, RuntimeError, ...
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        where = f"the Ray cluster at {address}" if address else "a local Ray"
        raise ClusterError(f"cannot start or join {where}: {first}") from None
    return Cluster(address, address is None, ray.get_runtime_context().get_node_id(),
                   live_nodes(), dashboard=dashboard)


def disconnect() -> None:
    """Leave the cluster (a local Ray started here stops with it)."""
    with contextlib.suppress(Exception):
        import ray

        if ray.is_initialized():
            ray.shutdown()


def check_cluster_for(cluster: Cluster, db_url: str) -> None:
    """Refuse what cannot work on this cluster, before anything is queued: a SQLite
    database on a cluster of several nodes (a file on one machine the other nodes cannot
    share: PostgreSQL it must be), and a cluster with no node that has TORCS."""
    from torcs_lab.db.engine import sqlite_path
    from torcs_lab.db.errors import mask_url

    if sqlite_path(db_url) is not None and len(cluster.nodes) > 1:
        raise ClusterError(
            f"the Ray cluster at {cluster.address} has {len(cluster.nodes)} nodes, but the "
            f"results database {mask_url(db_url)} is a SQLite file on this machine, which "
            "the other nodes cannot share: give a PostgreSQL database every node reaches "
            "(--db postgresql://USER:PASSWORD@HOST/DBNAME); nothing was queued")
    if not cluster.torcs_nodes:
        raise ClusterError(
            f"no node of the Ray cluster at {cluster.address} offers the "
            f"'{TORCS_RESOURCE}' resource, so no node would take a run: start the nodes "
            f"where TORCS is installed (make setup) with ray start ... --resources "
            f"'{{\"{TORCS_RESOURCE}\": 1}}'; nothing was queued")
