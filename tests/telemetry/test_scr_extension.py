"""The robot's ``(pose x y z yaw)`` extension of the SCR state message: clients that know
only the standard fields keep working, the project's client ignores it in observations,
and the env exposes it (real TORCS)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from torcs_lab.common.sensors import STATE_FIELDS, STATE_SIZES
from torcs_lab.torcs import launcher, scr

pytestmark = pytest.mark.torcs

_GROUP = re.compile(rb"\(([A-Za-z]+)((?: [-+0-9.eE]+)*)\)")


def standard_client_parse(msg: bytes) -> dict[str, list[float]]:
    """A client written against the SCR championship's manual: it reads the groups it
    knows by name (each must have its documented size) and skips anything else."""
    out: dict[str, list[float]] = {}
    for name, vals in _GROUP.findall(msg.split(b"\0", 1)[0]):
        key = name.decode()
        if key not in STATE_SIZES:
            continue
        nums = [float(v) for v in vals.split()]
        assert len(nums) == STATE_SIZES[key], key
        out[key] = nums
    assert set(out) == set(STATE_FIELDS)
    return out


def strict_parse(msg: bytes) -> dict[str, list[float]]:
    """A client that refuses any group it does not know."""
    out: dict[str, list[float]] = {}
    for name, vals in _GROUP.findall(msg.split(b"\0", 1)[0]):
        key = name.decode()
        if key not in STATE_SIZES:
            raise ValueError(f"unknown group {key}")
        out[key] = [float(v) for v in vals.split()]
    return out


def first_messages(monkeypatch: pytest.MonkeyPatch, pose: bool, n: int = 30) -> list[bytes]:
    """The first ``n`` state messages of a race on g-track-1, full throttle straight on."""
    monkeypatch.setenv("TORCS_LAB_SCR_POSE", "1" if pose else "0")
    proc = launcher.TorcsProcess()
    try:
        port = launcher.free_udp_port()
        with scr.SCRClient("127.0.0.1", port, timeout_s=10.0) as client:
            proc.start(launcher.RaceSpec("g-track-1", port=port,
                                         client_port=client.local_port))
            client.identify(timeout_s=10.0, alive=proc.alive)
            msgs = []
            for _ in range(n):
                msgs.append(client.recv())
                client.send(scr.format_action(0.0, 1.0, 0.0, 1))
            return msgs
    finally:
        proc.close()


def test_extension_is_appended_and_ignored_by_standard_clients(
        torcs_robot: None, monkeypatch: pytest.MonkeyPatch) -> None:
    with_pose = first_messages(monkeypatch, pose=True)
    without = first_messages(monkeypatch, pose=False)
    for a, b in zip(with_pose, without, strict=True):
        groups = scr.parse_groups(a)
        assert list(groups) == [*STATE_FIELDS, scr.POSE_GROUP]  # appended after the standard
        assert len(groups[scr.POSE_GROUP]) == 4
        # the same race (deterministic): a standard client reads the same values either way
        assert standard_client_parse(a) == standard_client_parse(b)
        # without the extension the message is exactly the championship's
        assert list(strict_parse(b)) == list(STATE_FIELDS)
        with pytest.raises(ValueError, match="unknown group pose"):
            strict_parse(a)
    # the position moves with the car: world metres, heading in radians
    x0, y0, _, yaw0 = scr.parse_groups(with_pose[0])[scr.POSE_GROUP]
    x1, y1, _, _ = scr.parse_groups(with_pose[-1])[scr.POSE_GROUP]
    speed = scr.parse_groups(with_pose[-1])["speedX"][0] / 3.6
    assert 0 < np.hypot(x1 - x0, y1 - y0) < 30 * 0.021 * max(speed, 1.0) + 1.0
    assert -np.pi <= yaw0 <= np.pi


@pytest.mark.parametrize("native", [True, False])
def test_project_parser_ignores_the_extension(torcs_robot: None,
                                               monkeypatch: pytest.MonkeyPatch,
                                               native: bool) -> None:
    with_pose = first_messages(monkeypatch, pose=True, n=5)
    without = first_messages(monkeypatch, pose=False, n=5)
    pa, pb = scr.StateParser(use_native=native), scr.StateParser(use_native=native)
    for a, b in zip(with_pose, without, strict=True):
        oa, ob = pa.parse(a), pb.parse(b)
        assert list(oa) == list(ob) == list(STATE_FIELDS)
        for k in STATE_FIELDS:
            np.testing.assert_array_equal(oa[k], ob[k])
    assert pa.slices()[scr.POSE_GROUP] == slice(79, 83)


def test_env_pose(torcs_robot: None, monkeypatch: pytest.MonkeyPatch) -> None:
    from torcs_lab.torcs.env import TorcsEnv

    env = TorcsEnv("g-track-1")
    try:
        obs, _ = env.reset()
        assert set(obs) == set(STATE_FIELDS)  # the observation is unchanged
        x, y, z, yaw = env.pose()
        for _ in range(100):
            obs, *_ = env.step([0.0, 1.0, 0.0])
        x1, y1, _, _ = env.pose()
        assert np.hypot(x1 - x, y1 - y) == pytest.approx(float(obs["distRaced"][0]) + 25.0,
                                                         rel=0.05)
    finally:
        env.close()
    monkeypatch.setenv("TORCS_LAB_SCR_POSE", "0")
    env = TorcsEnv("g-track-1")
    try:
        env.reset()
        assert env.pose() is None  # a server without the extension
    finally:
        env.close()
