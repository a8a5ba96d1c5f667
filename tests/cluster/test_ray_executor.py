"""The Ray executor on a real multi-node Ray cluster on this machine (Ray's own test
utility), against the real PostgreSQL server of tests/conftest.py, with the stand-in
trainer (the simulator is not what these tests are about; tests/cluster/test_ray_torcs.py
trains on real TORCS): runs of two experiments spread over two nodes, a node removed
mid-run and its run finishing on another one with its episodes intact, and SQLite
refused on a cluster of several nodes before anything is queued."""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

import pytest
from cluster_helpers import STANDIN, add_worker, wait_for
from sqlalchemy import select

from torcs_lab import db
from torcs_lab.db.models import Run

pytestmark = [pytest.mark.cluster, pytest.mark.postgres]

EPISODES = 16
TOML = f"""
[defaults]
steps = {EPISODES * 500}
seeds = [0]
tracks = ["g-track-1"]
checkpoint_every = 2
episode = {{ kind = "constant", max_steps = 500 }}

[experiments.alpha]
description = "first experiment"

[experiments.beta]
description = "second experiment"
reward.center = 0.5
"""


def _standin() -> object:
    sys.path.insert(0, str(Path(STANDIN.split(":")[0]).parent))
    import standin_trainer

    return standin_trainer


def _nodes(engine: object, run_id: int) -> list[dict]:
    with engine.connect() as conn:  # type: ignore[attr-defined]
        return conn.scalar(select(Run.nodes).where(Run.id == run_id)) or []


def _running_on(engine: object, run_id: int) -> str | None:
    nodes = _nodes(engine, run_id)
    if nodes and nodes[-1]["status"] is None and db.episode_count(engine, run_id) >= 3:
        return nodes[-1]["node"]
    return None


def test_runs_spread_over_nodes_and_a_lost_node_costs_only_episodes_since_the_checkpoint(
        ray_cluster, cli, pg_url: str, tmp_path: Path) -> None:
    cluster = ray_cluster(workers=2, STANDIN_EPISODE_S="0.5")
    (tmp_path / "experiments.toml").write_text(TOML)

    # SQLite on a cluster of three nodes: refused before anything is queued or created
    sqlite = tmp_path / "results" / "torcs-lab.db"
    res = cli.run("run", "alpha", "--executor", "ray", "--ray-address", cluster.address,
                  "--db", f"sqlite:///{sqlite}", TORCS_LAB_TRAINER=STANDIN)
    assert res.returncode == 2, res.stderr
    err = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "SQLite" in err[0] and "PostgreSQL" in err[0], res.stderr
    assert "nothing was queued" in err[0]
    assert not sqlite.exists()

    # two experiments queued, one `worker --executor ray` trains both over two nodes
    for exp in ("alpha", "beta"):
        assert cli.run("queue", exp, "--db", pg_url).returncode == 0
    shared = tmp_path / "shared-checkpoints"
    p = cli.start("worker", "--executor", "ray", "--ray-address", cluster.address,
                  "--db", pg_url, "--storage", str(shared), TORCS_LAB_TRAINER=STANDIN)
    engine = db.open_engine(pg_url)
    try:
        where = wait_for(lambda: (a := _running_on(engine, 1)) and (b := _running_on(engine, 2))
                         and (a, b), timeout=120, what="both runs training on their nodes")
        assert where[0] != where[1], "the two runs share a node"
        victim = next(n for n in cluster.worker_nodes if n.node_id == where[0])
        before = db.episodes_frame(engine, [1]).set_index("index")["created"]
        cluster.remove_node(victim, allow_graceful=False)  # the machine is gone
        info = db.get_run(engine, 1)
        assert info.checkpoint_dir is not None and info.checkpoint_dir.parent == shared
        state = json.loads((info.checkpoint_dir / "standin-checkpoint.json").read_text())
        add_worker(cluster)  # a replacement machine joins
        out, errtext = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.communicate(timeout=60)
    assert p.returncode == 0, errtext
    # the second attempt resumed (Ray's retry took the run over, or the worker saw its
    # dead worker first and re-queued it: either way it resumes)
    assert "run1 alpha/default s0: resuming from its checkpoint at episode" in errtext

    standin = _standin()
    for rid, center in ((1, 1.0), (2, 0.5)):
        info = db.get_run(engine, rid)
        assert info.status == "done" and info.steps_done == EPISODES * 500
        df = db.episodes_frame(engine, [rid])
        assert df["index"].tolist() == list(range(EPISODES))  # contiguous, none doubled
        assert df["episode_return"].tolist() == pytest.approx(
            [standin.fake_return(0, i, center) for i in range(EPISODES)])
    # the lost run: two attempts, on two nodes; what was before its checkpoint stayed
    lost = _nodes(engine, 1)
    assert [n["status"] for n in lost] == ["lost", "done"]
    assert lost[0]["node"] == where[0] and lost[1]["node"] != where[0]
    assert all(n["executor"] == "ray" and n["address"] == "127.0.0.1" for n in lost)
    assert db.get_run(engine, 1).attempts == 2
    k = state["next_episode"]
    assert k >= 2
    after = db.episodes_frame(engine, [1]).set_index("index")["created"]
    assert (after.loc[before.index[before.index < k]]
            == before.loc[before.index < k]).all()
    other = _nodes(engine, 2)
    assert [n["status"] for n in other] == ["done"] and other[0]["node"] == where[1]
    engine.dispose()


def test_ctrl_c_of_the_driver_cancels_cleanly_and_resume_continues(cli, tmp_path: Path
                                                                   ) -> None:
    """On a local Ray (one node: SQLite is fine): Ctrl-C stops the running tasks cleanly,
    the runs not started yet stay queued, `--resume` continues without a gap."""
    from cluster_helpers import assert_nothing_left

    (tmp_path / "experiments.toml").write_text(TOML.replace("[experiments.beta]", """
[experiments.alpha.variants.one]
[experiments.alpha.variants.two]
reward.center = 0.2
[experiments.alpha.variants.three]
reward.center = 0.4
[experiments.beta]"""))
    url = f"sqlite:///{tmp_path / 'results' / 'torcs-lab.db'}"
    p = cli.start("run", "alpha", "--executor", "ray", "--db", url, TORCS_LAB_TRAINER=STANDIN,
                  STANDIN_EPISODE_S="0.5")
    engine = None
    try:
        engine = wait_for(lambda: db.open_engine(url, create=False), timeout=60,
                          what="the database")
        wait_for(lambda: db.episode_count(engine, 1) >= 3 and db.episode_count(engine, 2) >= 3,
                 timeout=120, what="two runs training")
        p.send_signal(signal.SIGINT)
        out, errtext = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, errtext
    assert "stopped with a checkpoint at the start of the episode in flight" in out
    assert "`torcs-lab run alpha --resume --executor ray` continues exactly from there" in out
    status = {r.id: r.status for r in db.list_runs(engine)}
    assert status == {1: "cancelled", 2: "cancelled", 3: "queued"}, status
    kept = {rid: db.episodes_frame(engine, [rid]).set_index("index")["created"]
            for rid in (1, 2)}
    res = cli.run("run", "alpha", "--resume", "--executor", "ray", "--db", url,
                  TORCS_LAB_TRAINER=STANDIN)
    assert res.returncode == 0, res.stderr
    for rid in (1, 2, 3):
        df = db.episodes_frame(engine, [rid])
        assert db.get_run(engine, rid).status == "done"
        assert df["index"].tolist() == list(range(EPISODES))
    for rid, before in kept.items():  # the episodes before the stop: the same rows
        after = db.episodes_frame(engine, [rid]).set_index("index")["created"]
        assert (after.loc[before.index] == before).all()
    engine.dispose()
    assert_nothing_left()
