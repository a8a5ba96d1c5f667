"""TorcsEnv and the torcslab robot against the real TORCS simulator."""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest
from torcs_helpers import alive, torcs_children

from torcs_lab.common.sensors import STATE_FIELDS
from torcs_lab.torcs import launcher, scr, tracks
from torcs_lab.torcs.controllers import scripted_action
from torcs_lab.torcs.env import (
    TorcsCrashed,
    TorcsEnv,
    TorcsError,
    TorcsNotInstalled,
    TorcsTimeout,
)

pytestmark = pytest.mark.torcs


@pytest.fixture
def env():
    e = TorcsEnv("g-track-1")
    yield e
    e.close()


def _drive(env: TorcsEnv, obs: dict, n: int, **kw) -> tuple[dict, dict, bool]:
    info: dict = {}
    for _ in range(n):
        obs, reward, term, trunc, info = env.step(scripted_action(obs, **kw))
        assert trunc is False
        if term:
            return obs, info, True
    return obs, info, False


# ------------------------------------------------------------------ protocol level


def test_handshake_with_custom_angles_over_plain_scr() -> None:
    """A bare SCR client (no TorcsEnv) identifies and gets sensors at its own angles."""
    proc = launcher.TorcsProcess()
    try:
        port = launcher.free_udp_port()
        proc.start(launcher.RaceSpec(track="g-track-1", port=port))
        angles = [-90.0] * 9 + [0.0] + [90.0] * 9
        with scr.SCRClient("127.0.0.1", port, angles=angles, timeout_s=10) as c:
            c.identify(alive=proc.alive)
            obs = scr.StateParser().parse(c.recv())
            tr, pos = obs["track"], float(obs["trackPos"][0])
            width = tracks.find_track("g-track-1").width_m
            # -90 looks left, +90 right: on the start straight those are the border distances
            np.testing.assert_allclose(tr[:9], (1 - pos) * width / 2, rtol=1e-3)
            np.testing.assert_allclose(tr[10:], (1 + pos) * width / 2, rtol=1e-3)
            assert tr[9] > width  # straight ahead: along the road
            assert obs["curLapTime"][0] < 0.1  # the first message comes at the green light
            c.send(scr.format_action(0.0, 0.5, 0.0, 1))
            assert obs["distRaced"][0] < scr.StateParser().parse(c.recv())["distRaced"][0] + 1
    finally:
        proc.close()


def test_robot_ignores_other_clients() -> None:
    """Only the launching client may drive: a stranger on the same port is ignored."""
    proc = launcher.TorcsProcess()
    try:
        port = launcher.free_udp_port()
        owner = scr.SCRClient("127.0.0.1", port, timeout_s=5)
        stranger = scr.SCRClient("127.0.0.1", port, timeout_s=5)
        proc.start(launcher.RaceSpec(track="g-track-1", port=port, client_port=owner.local_port))
        with pytest.raises(TorcsTimeout):
            stranger.identify(timeout_s=0.5, alive=proc.alive)
        owner.identify(alive=proc.alive)
        assert scr.StateParser().parse(owner.recv())["speedX"].shape == (1,)
        owner.close()
        stranger.close()
    finally:
        proc.close()


def test_observation_layout_and_ranges(env: TorcsEnv) -> None:
    obs, info = env.reset()
    assert list(obs) == list(STATE_FIELDS)
    assert env.observation_space.contains(obs)
    assert info["step"] == 0 and info["termination"] is None and info["laps"] == 0
    focus_reads = 0
    for _ in range(300):
        obs, reward, term, trunc, info = env.step(scripted_action(obs))
        assert env.observation_space.contains(obs), {k: v for k, v in obs.items()}
        assert reward == 0.0 and not term and not trunc
        if (obs["focus"] != -1).all():
            focus_reads += 1
            assert obs["focus"][2] == pytest.approx(obs["track"][9], rel=1e-4)  # both 0 deg
        else:
            assert (obs["focus"] == -1).all()
    assert 5 <= focus_reads <= 8  # once per simulated second, as in the championship
    assert 60 < obs["speedX"][0] < 100  # km/h
    assert 0 < obs["rpm"][0] < 10_000
    assert (obs["opponents"] == 200).all()  # alone on the track
    assert obs["gear"][0] >= 1
    assert info["step"] == 300
    # robot calls come every 10 or 11 physics ticks of 2 ms: ~0.021 s each
    assert info["sim_time"] == pytest.approx(300 * 0.021, rel=0.05)
    assert info["distance_raced"] == pytest.approx(float(obs["distRaced"][0]))


def test_scripted_lap_stays_on_road_and_ends_race() -> None:
    env = TorcsEnv("g-track-1", reward_fn=lambda o: float(o["speedX"][0]))
    try:
        obs, info = env.reset(options={"laps": 1})
        worst, rewards, steps = 0.0, [], 0
        while True:
            obs, reward, term, trunc, info = env.step(scripted_action(obs))
            steps += 1
            if term:
                break
            worst = max(worst, abs(float(obs["trackPos"][0])))
            rewards.append(reward)
            assert steps < 10_000
        assert worst < 0.9, f"left the road (|trackPos| up to {worst:.2f})"
        assert info["termination"] == "race_end"
        assert info["laps"] == 1 and len(info["lap_times"]) == 1
        assert 80 < info["best_lap"] < 120  # ~98 s at 80 km/h on 2,058 m
        assert info["distance_raced"] >= tracks.find_track("g-track-1").length_m - 1
        assert rewards[-1] == pytest.approx(float(obs["speedX"][0]), rel=0.2)
        with pytest.raises(TorcsError, match="reset"):
            env.step([0, 0, 0])
    finally:
        env.close()


def test_same_actions_give_same_observations(env: TorcsEnv) -> None:
    runs = []
    for _ in range(2):
        obs, _ = env.reset()
        rng = np.random.default_rng(7)
        seq = []
        for _ in range(400):
            a = scripted_action(obs) + rng.normal(0, 0.2, 3).astype(np.float32)
            obs, *_ = env.step(a)
            seq.append(np.concatenate([obs[k] for k in STATE_FIELDS]))
        runs.append(np.array(seq))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_resets_onto_three_tracks(env: TorcsEnv) -> None:
    starts = {}
    for name in ("forza", "aalborg", "e-track-5"):
        t0 = time.perf_counter()
        obs, info = env.reset(options={"track": name})
        assert time.perf_counter() - t0 < 5
        assert info["track"] == name == env.track
        obs, info, _ = _drive(env, obs, 100)
        length = tracks.find_track(name).length_m
        assert 0 <= obs["distFromStart"][0] <= length + 1
        starts[name] = round(float(obs["distFromStart"][0]))
    assert len(set(starts.values())) == 3  # different tracks, different start lines


def test_two_envs_in_parallel() -> None:
    a, b = TorcsEnv("g-track-1"), TorcsEnv("forza", control_hz=5)
    try:
        oa, _ = a.reset()
        ob, _ = b.reset()
        assert a.race.client.port != b.race.client.port
        for _ in range(100):
            oa, *_ = a.step(scripted_action(oa))
            ob, *_ = b.step(scripted_action(ob))
        # 5 Hz: each step is 10 robot ticks, so b has driven ~10x further
        assert b.step(scripted_action(ob))[4]["sim_time"] == pytest.approx(101 * 0.21, rel=0.05)
        assert float(ob["distRaced"][0]) > 5 * float(oa["distRaced"][0] + 25)
    finally:
        a.close()
        b.close()


def test_off_road_sensors_are_minus_one(env: TorcsEnv) -> None:
    obs, _ = env.reset()
    for _ in range(2000):
        obs, *_ = env.step([1.0, 0.6, 0.0])  # full left lock
        if abs(obs["trackPos"][0]) > 1.05:
            break
    assert abs(obs["trackPos"][0]) > 1
    assert (obs["track"] == -1).all() and (obs["focus"] == -1).all()
    assert env.observation_space.contains(obs)


def test_elimination_is_reported(env: TorcsEnv) -> None:
    """A car that does not move is eliminated after 84.5 + length/10 s: terminated."""
    slow = TorcsEnv("e-track-5", control_hz=5)  # short track: eliminated after ~247 s
    try:
        obs, info = slow.reset()
        for _ in range(5000):
            obs, reward, term, trunc, info = slow.step([0.0, 0.0, 1.0])
            if term:
                break
        assert term and info["termination"] == "eliminated"
        limit = 84.5 + tracks.find_track("e-track-5").length_m / 10
        assert info["sim_time"] == pytest.approx(limit, rel=0.1)
    finally:
        slow.close()


# ------------------------------------------------------------------ failures


def test_robot_timeout_raises_and_reset_recovers() -> None:
    env = TorcsEnv("g-track-1", timeout_s=0.3)
    try:
        obs, _ = env.reset()
        env.step([0, 0.5, 0])
        time.sleep(0.8)  # longer than the robot waits for an action
        with pytest.raises(TorcsTimeout, match="waited more than"):
            env.step([0, 0.5, 0])
        obs, info = env.reset()
        assert info["step"] == 0
        env.step([0, 0.5, 0])
    finally:
        env.close()


def test_hung_simulator_raises_timeout() -> None:
    env = TorcsEnv("g-track-1", timeout_s=0.5)
    try:
        env.reset()
        pid = env.race.process.proc.pid
        os.kill(pid, signal.SIGSTOP)
        try:
            with pytest.raises(TorcsTimeout, match="hung"):
                env.step([0, 0.5, 0])
        finally:
            if alive(pid):
                os.kill(pid, signal.SIGCONT)
        assert not alive(pid)  # the hung race was killed
        env.reset()
        env.step([0, 0.5, 0])
    finally:
        env.close()


def test_crash_mid_episode_raises_and_reset_recovers(env: TorcsEnv) -> None:
    env.reset()
    env.step([0, 0.5, 0])
    os.kill(env.race.process.proc.pid, signal.SIGKILL)
    time.sleep(0.1)
    with pytest.raises(TorcsCrashed, match="exit status"):
        for _ in range(3):
            env.step([0, 0.5, 0])
    obs, info = env.reset()
    env.step(scripted_action(obs))


def test_close_leaves_no_torcs_behind() -> None:
    env = TorcsEnv("g-track-1")
    env.reset()
    pid = env.race.process.proc.pid
    local = env.race.process.local_dir
    assert alive(pid)
    env.close()
    env.close()  # twice is fine
    assert not alive(pid)
    assert not local.exists()
    assert torcs_children() == []


def test_exception_in_episode_still_cleans_up() -> None:
    pid = None
    with pytest.raises(RuntimeError):
        env = TorcsEnv("g-track-1")
        try:
            env.reset()
            pid = env.race.process.proc.pid
            raise RuntimeError("trainer bug")
        finally:
            env.close()
    assert pid is not None and not alive(pid)


# ------------------------------------------------------------------ bad input


def test_bad_actions(env: TorcsEnv) -> None:
    with pytest.raises(TorcsError, match="before reset"):
        env.step([0, 0, 0])
    env.reset()
    for bad, field in (
        ([math.nan, 0, 0], "steer"),
        ([0, math.inf, 0], "accel"),
        ([0, 0, -math.inf], "brake"),
    ):
        with pytest.raises(ValueError, match=field):
            env.step(bad)
    with pytest.raises(ValueError, match="expected 3"):
        env.step([0, 0])
    with pytest.raises(ValueError, match="numbers"):
        env.step(["left", 0, 0])
    obs, *_ = env.step(np.array([5.0, 2.0, -1.0]))  # clipped, not an error
    assert env.observation_space.contains(obs)


def test_manual_gear() -> None:
    env = TorcsEnv("g-track-1", manual_gear=True)
    try:
        assert env.action_space.shape == (4,)
        obs, _ = env.reset()
        for _ in range(150):
            obs, *_ = env.step([0.0, 1.0, 0.0, 1])
        assert obs["gear"][0] == 1  # no automatic upshift
        with pytest.raises(ValueError, match="gear"):
            env.step([0.0, 1.0, 0.0, math.nan])
        for _ in range(50):
            obs, *_ = env.step([0.0, 1.0, 0.0, 9])  # clipped to 6
        assert obs["gear"][0] == 6
    finally:
        env.close()


def _speeds(env: TorcsEnv, actions: list[list[float]]) -> list[float]:
    env.reset()
    out = []
    for a in actions:
        obs, *_ = env.step(a)
        out.append(float(obs["speedX"][0]))
    return out


def test_one_pedal_is_the_throttle_above_zero_and_the_brake_below() -> None:
    from torcs_lab.common.control import split_pedal

    one = TorcsEnv("g-track-1", pedals="one")
    try:
        assert one.action_space.shape == (2,)
        assert one.action_space.low.tolist() == [-1.0, -1.0]
        # full throttle, hard brake, then part throttle with a little steering
        plan = [[0.0, 1.0]] * 120 + [[0.0, -1.0]] * 25 + [[0.02, 0.4]] * 15
        speeds = _speeds(one, plan)
        with pytest.raises(ValueError, match=r"expected 2: \[steer, pedal\]"):
            one.step([0.0, 1.0, 0.0])
        with pytest.raises(ValueError, match="pedal"):
            one.step([0.0, math.nan])
    finally:
        one.close()
    assert speeds[119] > 40 and speeds[144] < speeds[119] - 15, speeds  # it accelerates, brakes
    two = TorcsEnv("g-track-1")
    try:  # the same drive through the paper's three values, deterministically the same
        assert _speeds(two, [[s, *split_pedal(p)] for s, p in plan]) == speeds
    finally:
        two.close()


def test_full_lock_kmh_is_the_steer_scaled_by_the_speed() -> None:
    """A limited env driving steer s is an unlimited one driving s * steer_scale(speed),
    the speed read off the observation the action answers (the simulator is deterministic)."""
    from torcs_lab.common.control import steer_scale

    plan = [[0.0, 1.0, 0.0]] * 100 + [[1.0, 0.5, 0.0]] * 30 + [[-0.6, 0.3, 0.0]] * 20
    limited, plain = TorcsEnv("g-track-1", full_lock_kmh=25.0), TorcsEnv("g-track-1")
    try:
        assert limited.full_lock_kmh == 25.0
        got, want = [], []
        for env, scaled in ((limited, False), (plain, True)):
            obs, _ = env.reset()
            out = got if env is limited else want
            for steer, accel, brake in plan:
                if scaled:
                    steer *= steer_scale(float(obs["speedX"][0]), 25.0)
                obs, *_ = env.step([steer, accel, brake])
                out.append((float(obs["angle"][0]), float(obs["trackPos"][0]),
                            float(obs["speedX"][0])))
    finally:
        limited.close()
        plain.close()
    assert got == want
    assert max(s for *_, s in got[100:]) > 40  # fast enough for the limit to bite
    assert abs(got[129][1] - got[99][1]) > 0  # and it steered


def test_speed_limit_kmh_cuts_the_throttle_at_the_speed() -> None:
    """A limited env driving accel a is an unlimited one driving limited_accel(a, speed,
    limit), the speed read off the observation the action answers, with either pedal
    layout; the brake and the steer are the agent's; the limit may change between episodes."""
    from torcs_lab.common.control import limited_accel, split_pedal

    plan = [[0.0, 1.0]] * 200 + [[0.0, -1.0]] * 20 + [[0.05, 0.6]] * 30
    limited, plain = TorcsEnv("g-track-1", pedals="one", speed_limit_kmh=40.0), \
        TorcsEnv("g-track-1")
    try:
        assert limited.speed_limit_kmh == 40.0 and plain.speed_limit_kmh is None
        got, want = [], []
        for env in (limited, plain):
            obs, _ = env.reset()
            out = got if env is limited else want
            for steer, pedal in plan:
                accel, brake = split_pedal(pedal)
                if env is plain:
                    accel = limited_accel(accel, float(obs["speedX"][0]), 40.0)
                    obs, *_ = env.step([steer, accel, brake])
                else:
                    assert env.command([steer, pedal])[1:3] == (
                        limited_accel(accel, float(obs["speedX"][0]), 40.0), brake)
                    obs, *_ = env.step([steer, pedal])
                out.append((float(obs["speedX"][0]), float(obs["trackPos"][0])))
        assert got == want
        speeds = [v for v, _ in got]
        assert 35 < max(speeds[:200]) < 45  # at the limit, not past it (full throttle: ~70)
        assert speeds[219] < speeds[199] - 10  # the brake is the agent's under the limit
        # a lower limit for the next episode (what the trainer does between episodes)
        with pytest.raises(ValueError, match="speed_limit_kmh = 0"):
            limited.speed_limit_kmh = 0
        assert limited.speed_limit_kmh == 40.0
        limited.speed_limit_kmh = 25.0
        obs, _ = limited.reset()
        speeds = []
        for _ in range(150):
            obs, *_ = limited.step([0.0, 1.0])
            speeds.append(float(obs["speedX"][0]))
        assert 20 < max(speeds) < 30
        limited.speed_limit_kmh = None  # off again: full throttle
        assert limited.command([0.0, 1.0])[1] == 1.0
    finally:
        limited.close()
        plain.close()


def test_bad_constructor_arguments() -> None:
    with pytest.raises(tracks.UnknownTrackError, match="installed tracks: .*g-track-1"):
        TorcsEnv("no-such-track")
    for hz in (0, -5, 7, 60, math.nan):
        with pytest.raises(ValueError, match="control_hz"):
            TorcsEnv(control_hz=hz)
    with pytest.raises(ValueError, match="exactly 19"):
        TorcsEnv(angles=[0.0] * 5)
    with pytest.raises(ValueError, match=r"angles\[1\]"):
        TorcsEnv(angles=[0.0, math.nan] + [0.0] * 17)
    for t in (0, -1, math.inf):
        with pytest.raises(ValueError, match="timeout_s"):
            TorcsEnv(timeout_s=t)
    for s in ("localhost", "host:port", "host:0", ":3001"):
        with pytest.raises(ValueError, match="server"):
            TorcsEnv(server=s)
    with pytest.raises(ValueError, match="pedals = 'both'; allowed: separate, one"):
        TorcsEnv(pedals="both")
    for v in (0, -10.0, math.nan, "60"):
        with pytest.raises(ValueError, match="full_lock_kmh"):
            TorcsEnv(full_lock_kmh=v)
    for v in (0, -10.0, math.nan, math.inf, "60", True):
        with pytest.raises(ValueError, match="speed_limit_kmh"):
            TorcsEnv(speed_limit_kmh=v)


def test_bad_reset_options_and_car() -> None:
    env = TorcsEnv("g-track-1", car="no-such-car")
    try:
        with pytest.raises(ValueError, match="unknown car 'no-such-car'.*car1-trb1"):
            env.reset()
        env.car = "car1-trb1"
        with pytest.raises(tracks.UnknownTrackError, match="nowhere"):
            env.reset(options={"track": "nowhere"})
        with pytest.raises(ValueError, match="allowed: track, laps"):
            env.reset(options={"trak": "forza"})
        with pytest.raises(ValueError, match="laps"):
            env.reset(options={"laps": 0})
        env.reset()  # still usable
    finally:
        env.close()


def test_missing_torcs_points_to_make_setup(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TORCS_LAB_TORCS_BIN", "/nonexistent/torcs-bin")
    env = TorcsEnv("g-track-1")
    with pytest.raises(TorcsNotInstalled, match="make setup"):
        env.reset()
    env.close()


def test_range_finders_match_exhaustive_geometry(monkeypatch: pytest.MonkeyPatch) -> None:
    """The segment walk finds the same border crossings as testing every segment."""
    angles = [-90, -60, -45, -30, -20, -10, -5, -2, -1, 0, 1, 2, 5, 10, 20, 30, 45, 60, 90]
    runs = {}
    for mode in ("0", "1"):
        monkeypatch.setenv("TORCS_LAB_SCR_EXHAUSTIVE", mode)
        env = TorcsEnv("e-track-3", angles=angles)
        try:
            obs, _ = env.reset()
            seq = []
            for _ in range(1500):
                obs, *_ = env.step(scripted_action(obs, target_kmh=60))
                seq.append(np.concatenate([obs["track"], obs["focus"]]))
            runs[mode] = np.array(seq)
        finally:
            env.close()
    diff = np.abs(runs["0"] - runs["1"])
    assert (diff < 1e-3).mean() > 0.999
    assert diff.max() < 0.5  # only where arcs of neighbouring segments overlap slightly
    assert (runs["0"][:, :19] > 0).all()  # on the road throughout
    assert (runs["0"][:, :19] <= 200).all() and (runs["0"] == 200).any()


def test_gymnasium_env_checker(env: TorcsEnv) -> None:
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite Box bounds are intended (speeds, trackPos)
        check_env(env, skip_render_check=True)


def test_auto_gear_rule() -> None:
    from torcs_lab.torcs.env import DOWN_RPM, UP_RPM, auto_gear

    assert auto_gear(0, 900) == 1 and auto_gear(-1, 3000) == 1
    assert auto_gear(2, UP_RPM + 1) == 3 and auto_gear(6, 9500) == 6
    assert auto_gear(3, DOWN_RPM - 1) == 2 and auto_gear(1, 500) == 1
    assert auto_gear(4, 6000) == 4



def test_env_facts_come_from_common() -> None:
    from torcs_lab.common import control
    from torcs_lab.torcs import env as env_module

    assert env_module.ROBOT_TICK_S == 1.0 / control.ROBOT_HZ
    e = TorcsEnv("g-track-1", manual_gear=True, control_hz=10)
    assert e.action_repeat == control.action_repeat(10) == 5
    assert e.action_space.low.tolist() == [*control.ACTION_LOW, -1.0]
    assert e.action_space.high.tolist() == [*control.ACTION_HIGH, 6.0]
    e.close()


def test_step_uses_the_one_gearbox(env: TorcsEnv, monkeypatch: pytest.MonkeyPatch) -> None:
    """step() shifts through auto_gear, with the last observation's gear and rpm."""
    from torcs_lab.torcs import env as env_module

    calls: list[tuple[float, float]] = []

    def spy(gear: float, rpm: float) -> int:
        calls.append((gear, rpm))
        return 2  # not what the rule picks at the start (1)

    obs, _ = env.reset()
    monkeypatch.setattr(env_module, "auto_gear", spy)
    seen = []
    for _ in range(30):
        seen.append((float(obs["gear"][0]), float(obs["rpm"][0])))
        obs, *_ = env.step([0.0, 1.0, 0.0])
    assert calls == seen
    assert obs["gear"][0] == 2  # the spy's choice reached the car


def test_launch_retries_when_the_port_is_taken(monkeypatch: pytest.MonkeyPatch) -> None:
    import socket

    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    ports = [taken.getsockname()[1]]
    real = launcher.free_udp_port
    monkeypatch.setattr(launcher, "free_udp_port", lambda: ports.pop() if ports else real())
    env = TorcsEnv("g-track-1")
    try:
        obs, info = env.reset()  # first try: torcs-bin cannot bind and exits; then another port
        assert not ports and env.race.client.port != taken.getsockname()[1]
        assert info["step"] == 0
        env.step(scripted_action(obs))
    finally:
        env.close()
        taken.close()

def test_env_upshifts_under_full_throttle(env: TorcsEnv) -> None:
    obs, _ = env.reset()
    gears = set()
    for _ in range(400):
        obs, *_ = env.step(scripted_action(obs, target_kmh=200))
        gears.add(int(obs["gear"][0]))
    assert {1, 2, 3} <= gears


def test_next_race_is_prelaunched(env: TorcsEnv) -> None:
    obs, _ = env.reset()
    first = env.race.process.proc.pid
    assert env.race.standby_process is not None and env.race.standby_process.alive()
    standby = env.race.standby_process.proc.pid
    assert len(torcs_children()) == 2
    obs, *_ = _drive(env, obs, 300)
    obs, info = env.reset()
    assert env.race.process.proc.pid == standby and not alive(first)
    assert info["step"] == 0 and obs["distRaced"][0] < -24  # a fresh race, at the grid
    env.reset(options={"track": "forza"})  # other track: the standby does not fit
    assert env.race.process.proc.pid not in (first, standby)
    assert len(torcs_children()) == 1  # tracks change: no pre-launch until one repeats
    env.reset(options={"track": "forza"})
    assert len(torcs_children()) == 2


def test_pure_python_path_matches_compiled(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the C speed-ups (no `make robot` outputs) the env behaves the same."""
    runs = []
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(scr, "accelerators", lambda: scr.Accelerators(None, None))
        # what TorcsEnv builds its parser and action formatter from
        assert scr.StateParser().native is compiled
        assert (scr.fast_action_formatter() is scr.format_action) is not compiled
        env = TorcsEnv("g-track-1")
        try:
            obs, _ = env.reset()
            seq = []
            for _ in range(300):
                obs, *_ = env.step(scripted_action(obs))
                seq.append(np.concatenate([obs[k] for k in STATE_FIELDS]))
            runs.append(np.array(seq))
        finally:
            env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_timeout_default_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from torcs_lab.torcs.env import DEFAULT_TIMEOUT_S, default_timeout_s

    monkeypatch.delenv("TORCS_LAB_TIMEOUT_S", raising=False)
    assert default_timeout_s() == DEFAULT_TIMEOUT_S == 10.0
    monkeypatch.setenv("TORCS_LAB_TIMEOUT_S", "600")
    assert default_timeout_s() == 600.0
    for bad in ("0", "-3", "soon", "inf"):
        monkeypatch.setenv("TORCS_LAB_TIMEOUT_S", bad)
        with pytest.raises(ValueError, match="TORCS_LAB_TIMEOUT_S"):
            default_timeout_s()
