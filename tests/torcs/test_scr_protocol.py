"""SCR message parsing and formatting (pure; recorded strings, no simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torcs_lab.common.sensors import STATE_FIELDS, STATE_SIZES
from torcs_lab.torcs import scr
from torcs_lab.torcs.errors import ProtocolError

# Recorded from the torcslab robot at the green light on g-track-1.
RECORDED = (
    b"(angle 0.002069)(curLapTime 0.018)(damage 0)(distFromStart 2032.559082)"
    b"(distRaced -25.000244)(fuel 94)(gear 0)(lastLapTime 0)(opponents "
    + b" ".join([b"200"] * 36)
    + b")(racePos 1)(rpm 900.000002)(speedX -0.006843)(speedY 0.052643)(speedZ -0.000339)"
    b"(track 7.498114 7.631166 8.050686 8.851058 10.263908 12.929642 19.949007 200 64.919005 "
    b"33.905392 23.168311 16.987188 13.251858 10.939579 9.465941 8.518052 7.927499 7.60372 "
    b"7.501916)(trackPos 0.000253)(wheelSpinVel -1.120142 1.255633 -4.04192 4.098275)"
    b"(z 0.345152)(focus 37.405365 35.564071 33.905392 32.403969 31.038935)\x00"
)


def test_generic_parse_of_recorded_message() -> None:
    g = scr.parse_groups(RECORDED)
    assert list(g) == list(STATE_FIELDS)
    assert {k: len(v) for k, v in g.items()} == STATE_SIZES
    assert g["distRaced"] == [-25.000244]
    assert g["track"][7] == 200.0 and g["track"][0] == pytest.approx(7.498114)


@pytest.mark.parametrize("native", [True, False])
def test_state_parser_matches_generic(native: bool) -> None:
    p = scr.StateParser(use_native=native)
    for _ in range(3):  # first call learns the layout, later ones take the fast path
        obs = p.parse(RECORDED)
        assert set(obs) == set(STATE_FIELDS)
        for name, vals in scr.parse_groups(RECORDED).items():
            assert obs[name].dtype == np.float32 and obs[name].shape == (STATE_SIZES[name],)
            np.testing.assert_allclose(obs[name], np.array(vals, dtype=np.float32))


def test_state_parser_returns_fresh_arrays() -> None:
    p = scr.StateParser()
    a = p.parse(RECORDED)
    b = p.parse(RECORDED.replace(b"(angle 0.002069)", b"(angle -1.5)"))
    assert a["angle"][0] == pytest.approx(0.002069) and b["angle"][0] == pytest.approx(-1.5)


def test_state_parser_handles_foreign_servers() -> None:
    # Another server's style: other group order, exponents, no NUL.
    groups = scr.parse_groups(RECORDED)
    groups["track"] = ["1e+01"] * 19
    groups["angle"] = ["-2.5e-03"]
    order = ["track", "angle"] + [f for f in STATE_FIELDS if f not in ("track", "angle")]
    msg = b"".join(f"({k} {' '.join(str(v) for v in groups[k])})".encode() for k in order)
    p = scr.StateParser()
    p.parse(RECORDED)
    obs = p.parse(msg)
    assert obs["angle"][0] == pytest.approx(-2.5e-3)
    assert obs["track"].tolist() == [10.0] * 19



def test_state_parser_reports_each_new_layout() -> None:
    seen: list[dict[str, slice]] = []
    p = scr.StateParser(on_layout=seen.append)
    assert p.layout is None
    for _ in range(3):
        p.parse(RECORDED)
    assert len(seen) == 1  # learnt once, then the fast path
    assert seen[0] == p.slices() and seen[0]["angle"] == slice(0, 1)
    assert [g for g, _, _ in p.layout] == list(STATE_FIELDS)
    groups = scr.parse_groups(RECORDED)
    order = ["track"] + [f for f in STATE_FIELDS if f != "track"]
    p.parse(b"".join(f"({k} {' '.join(map(str, groups[k]))})".encode() for k in order))
    assert len(seen) == 2 and seen[1]["track"] == slice(0, 19) and p.layout[0][0] == "track"

def test_state_parser_rejects_incomplete_message() -> None:
    with pytest.raises(ProtocolError, match="lacks"):
        scr.StateParser().parse(b"(angle 0.1)(speedX 3)")
    with pytest.raises(ProtocolError, match="unterminated"):
        scr.parse_groups(b"(angle 0.1")
    with pytest.raises(ProtocolError, match="bad number"):
        scr.parse_groups(b"(angle x)")


def test_action_round_trip() -> None:
    msg = scr.format_action(-0.25, 0.5, 0.125, 3, clutch=0.5, focus=10, meta=0)
    assert msg.startswith(b"(accel 0.500000)(brake 0.125000)(gear 3)(steer -0.250000)")
    a = scr.parse_action(msg)
    assert a == {
        "accel": 0.5,
        "brake": 0.125,
        "gear": 3.0,
        "steer": -0.25,
        "clutch": 0.5,
        "focus": 10.0,
        "meta": 0.0,
    }
    assert scr.parse_action(b"(steer 0.1)")["gear"] == 1.0  # protocol default



def test_fast_action_formatter_matches_format_action() -> None:
    fmt = scr.fast_action_formatter()
    for args in ((-0.25, 0.5, 0.125, 3, 0.0, 0, 0), (1.0, 0.0, 1.0, -1, 0.5, 10, 1),
                 (0.1234567, 0.9999999, 0.0, 6, 0.0, 0, 0)):
        assert fmt(*args) == scr.format_action(*args)

def test_init_message_and_validation() -> None:
    assert scr.init_message() == (
        b"SCR(init -90 -80 -70 -60 -50 -40 -30 -20 -10 0 10 20 30 40 50 60 70 80 90)"
    )
    assert scr.init_message([0.5] * 19, client_id="bot").startswith(b"bot(init 0.5 0.5")
    with pytest.raises(ValueError, match="exactly 19"):
        scr.init_message([0.0] * 18)
    with pytest.raises(ValueError, match=r"angles\[3\]"):
        scr.init_message([0.0] * 3 + [math.nan] + [0.0] * 15)
    with pytest.raises(ValueError, match=r"angles\[0\]"):
        scr.init_message([200.0] + [0.0] * 18)


def test_shutdown_reason() -> None:
    assert scr.shutdown_reason(b"***shutdown***\x00(reason eliminated)\x00") == "eliminated"
    assert scr.shutdown_reason(b"***shutdown***\x00") == "race_end"  # other servers


def test_client_validates_arguments() -> None:
    with pytest.raises(ValueError, match="port"):
        scr.SCRClient(port=0)
    with pytest.raises(ValueError, match="timeout_s"):
        scr.SCRClient(port=3001, timeout_s=0)
