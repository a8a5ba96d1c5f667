"""ObservationBuilder: masks, order, scaling, off-road sentinel, errors."""

from __future__ import annotations

import numpy as np
import pytest

from torcs_lab.agent import ObservationBuilder
from torcs_lab.common.config import Sensors


def scr_obs(track: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """An SCR-like sensor dict with distinct values per field (plus fields the agent ignores)."""
    f = lambda *v: np.asarray(v, dtype=np.float32)  # noqa: E731
    return {
        "angle": f(np.pi / 4),
        "track": np.arange(19, dtype=np.float32) * 10.0 if track is None else track,
        "trackPos": f(-0.25),
        "speedX": f(150.0), "speedY": f(-3.0), "speedZ": f(0.6),
        "wheelSpinVel": f(10.0, 20.0, 30.0, 40.0),
        "rpm": f(5000.0),
        "damage": f(12.0), "distFromStart": f(100.0), "opponents": np.full(36, 200, np.float32),
    }


def test_all_mask_order_and_scaling() -> None:
    b = ObservationBuilder()
    v = b.build(scr_obs())
    assert b.dim == 29 and v.shape == (29,) and v.dtype == np.float32
    assert b.names[0] == "angle" and b.names[1] == "track[0]" and b.names[19] == "track[18]"
    assert b.names[20:24] == ["trackPos", "speedX", "speedY", "speedZ"]
    assert b.names[24:28] == [f"wheelSpinVel[{i}]" for i in range(4)] and b.names[28] == "rpm"
    expected = np.concatenate([[0.25], np.arange(19) * 10.0 / 200.0, [-0.25],
                               [0.5, -0.01, 0.002], [0.1, 0.2, 0.3, 0.4], [0.5]])
    np.testing.assert_allclose(v, expected, rtol=1e-6, atol=1e-7)


def test_even_and_odd_masks() -> None:
    even, odd = ObservationBuilder("even"), ObservationBuilder("odd")
    assert even.dim == 16 and odd.dim == 15
    assert [n for n in even.names if n.startswith("track[")] == \
        [f"track[{i}]" for i in range(0, 19, 2)]
    assert [n for n in odd.names if n.startswith("track[")] == \
        [f"track[{i}]" for i in range(1, 19, 2)]
    assert "track[9]" in odd.names  # the range finder straight ahead
    assert not any(n.startswith("wheelSpinVel") for n in even.names + odd.names)
    v = odd.build(scr_obs())
    np.testing.assert_allclose(v[1:10], np.arange(1, 19, 2) * 10.0 / 200.0, rtol=1e-6)
    assert v[-1] == pytest.approx(0.5)


def test_custom_mask_keeps_canonical_field_order() -> None:
    b = ObservationBuilder("custom", fields=["rpm", "track", "angle"], track_indices=[9, 0])
    assert b.names == ["angle", "track[9]", "track[0]", "rpm"]
    np.testing.assert_allclose(b.build(scr_obs()), [0.25, 0.45, 0.0, 0.5], rtol=1e-6)


def test_off_road_readings_pass_through_as_minus_one() -> None:
    v = ObservationBuilder().build(scr_obs(track=np.full(19, -1.0, np.float32)))
    assert np.all(v[1:20] == -1.0)
    assert v[0] == pytest.approx(0.25)  # the rest is scaled as usual


@pytest.mark.parametrize("mask,dim", [("all", 29), ("even", 16), ("odd", 15)])
def test_from_schema(mask: str, dim: int) -> None:
    assert ObservationBuilder.from_schema(Sensors(mask=mask)).dim == dim


def test_from_schema_custom() -> None:
    s = Sensors(mask="custom", fields=["speedX", "track"], track_indices=[1, 2, 3])
    assert ObservationBuilder.from_schema(s).names == ["track[1]", "track[2]", "track[3]", "speedX"]


def test_build_returns_a_new_array_each_call() -> None:
    b = ObservationBuilder()
    v1 = b.build(scr_obs())
    v2 = b.build(scr_obs(track=np.zeros(19, np.float32)))
    assert not np.shares_memory(v1, v2) and v1[5] != v2[5]


def test_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="mask"):
        ObservationBuilder("half")
    with pytest.raises(ValueError, match="unknown"):
        ObservationBuilder("custom", fields=["angle", "gear"])
    with pytest.raises(ValueError, match="track_indices"):
        ObservationBuilder("custom", fields=["track"], track_indices=[19])
    obs = scr_obs()
    del obs["rpm"]
    with pytest.raises(KeyError, match="rpm"):
        ObservationBuilder().build(obs)
    obs = scr_obs(track=np.zeros(18, np.float32))
    with pytest.raises(ValueError, match="track"):
        ObservationBuilder().build(obs)


def _mirrored_scr(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The sensor dict of the same moment with left and right swapped, written out by hand."""
    out = dict(obs)
    for k in ("angle", "trackPos", "speedY"):
        out[k] = -obs[k]
    out["track"] = obs["track"][::-1].copy()  # the default angles: -90 .. 90 deg
    w = obs["wheelSpinVel"]
    out["wheelSpinVel"] = np.array([w[1], w[0], w[3], w[2]], dtype=np.float32)
    return out


@pytest.mark.parametrize("mask", ["all", "even", "odd"])
def test_the_mirror_map_is_the_mirrored_sensors(mask: str) -> None:
    from torcs_lab.common.sensors import DEFAULT_ANGLES

    b = ObservationBuilder(mask)
    perm, sign = b.mirror(DEFAULT_ANGLES)
    x = b.build(scr_obs())
    np.testing.assert_array_equal(sign * x[perm], b.build(_mirrored_scr(scr_obs())))
    np.testing.assert_array_equal(sign * (sign * x[perm])[perm], x)  # twice: as it was
    off = b.build(scr_obs(track=np.full(19, -1.0, np.float32)))  # the off-road sentinel stays
    assert np.all((sign * off[perm])[[i for i, n in enumerate(b.names) if "track[" in n]] == -1)


def test_a_lopsided_selection_has_no_mirror() -> None:
    from torcs_lab.common.config import RunConfig
    from torcs_lab.common.sensors import DEFAULT_ANGLES

    b = ObservationBuilder("custom", ["track", "trackPos"], [3, 9, 15, 10])
    with pytest.raises(ValueError, match=r"range finder 10 .*mirror"):
        b.mirror(DEFAULT_ANGLES)
    sensors = {"mask": "custom", "fields": ["track", "trackPos"], "track_indices": [3, 9, 15, 10]}
    with pytest.raises(ValueError, match="mirror_replay"):
        RunConfig(mirror_replay=True, sensors=sensors)
    RunConfig(mirror_replay=True, sensors={**sensors, "track_indices": [3, 9, 15, 8, 10]})
