"""The agent's config is the run config's ``AgentConfig``; actor/critic follow the paper's
Figure 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pydantic
import pytest
import torch

from torcs_lab.agent.networks import Actor, Critic
from torcs_lab.common.config import AgentConfig, NoiseConfig, RunConfig
from torcs_lab.experiments.loader import ConfigError, load_experiments


def test_defaults_are_the_papers() -> None:
    c = AgentConfig()
    assert RunConfig().agent == c
    assert (c.gamma, c.tau, c.actor_lr, c.critic_lr, c.batch_size, c.buffer_size) == \
        (0.99, 0.001, 1e-4, 1e-3, 32, 100_000)
    assert c.actor_hidden == [300, 400] and c.critic_hidden == [300, 600]
    assert c.noise.theta == [0.6, 1.0, 1.0] and c.noise.mu == [0.0, 0.5, -0.1]
    assert c.noise.sigma == [0.3, 0.1, 0.05] and c.noise.decay_steps == 100_000


def test_round_trip_through_json() -> None:
    a = AgentConfig(gamma=0.9, norm="batch", activation="selu",
                    noise=NoiseConfig(kind="param", sigma=0.2, param_target_distance=0.3))
    assert a.noise.sigma == [0.2]  # one number: one value for every action dim
    assert AgentConfig.model_validate(a.model_dump(mode="json")) == a


@pytest.mark.parametrize("kw,field", [
    ({"norm": "group"}, "norm"), ({"activation": "gelu"}, "activation"),
    ({"critic_hidden": [300]}, "critic_hidden"), ({"tau": 0.0}, "tau"),
    ({"actor_hidden": []}, "actor_hidden"), ({"batch_size": 0}, "batch_size"),
    ({"policy_delay": 0}, "policy_delay"), ({"target_noise": -1}, "target_noise"),
    ({"target_noise_clip": -0.1}, "target_noise_clip"), ({"twin_critics": "both"}, "twin_critics"),
])
def test_bad_values_name_the_key(kw: dict, field: str) -> None:
    with pytest.raises(pydantic.ValidationError) as e:
        AgentConfig(**kw)
    assert [err["loc"][0] for err in e.value.errors()] == [field]


# The hashes of these configs as computed before TD3's options were added to AgentConfig:
# runs already in a database must keep their identity.
HASHES_BEFORE_TD3 = [
    ({}, "e403640b9c278b81"),
    ({"seed": 3, "agent": {"gamma": 0.95, "actor_hidden": [64, 64], "critic_hidden": [64, 64],
                           "norm": "batch", "noise": {"kind": "gaussian", "sigma": 0.2}}},
     "b9909ea04e97f6ec"),
    ({"tracks": ["g-track-2"], "eval_every": 1000, "reward": {"progress": 1.0},
      "agent": {"tau": 0.005, "batch_size": 64, "weight_decay": 0.01}}, "78259f4a7ba998b0"),
]


@pytest.mark.parametrize("data,digest", HASHES_BEFORE_TD3)
def test_td3_options_at_their_defaults_keep_the_config_hash(data: dict, digest: str) -> None:
    c = RunConfig.model_validate(data)
    assert c.config_hash() == digest
    assert "twin_critics" not in c.to_json() and "target_noise" not in c.to_json()
    # spelled out at their defaults, they are still the same run
    agent = {**data.get("agent", {}), "twin_critics": False, "policy_delay": 1,
             "target_noise": 0.0, "target_noise_clip": 0.5}
    assert RunConfig.model_validate({**data, "agent": agent}).config_hash() == digest
    # any of them on is another run
    for kw in ({"twin_critics": True}, {"policy_delay": 2}, {"target_noise": 0.2},
               {"target_noise_clip": 0.3}):
        other = RunConfig.model_validate({**data, "agent": {**data.get("agent", {}), **kw}})
        assert other.config_hash() != digest, kw


def test_td3_options_from_an_experiments_file(tmp_path: Path) -> None:
    p = tmp_path / "exp.toml"
    p.write_text("""
[experiments.td3]
steps = 1000
agent = { twin_critics = true, policy_delay = 2, target_noise = 0.2 }
""")
    (run,) = load_experiments(p, check_tracks=False).get("td3").runs()
    a = run.config.agent
    assert (a.twin_critics, a.policy_delay, a.target_noise, a.target_noise_clip) == \
        (True, 2, 0.2, 0.5)
    assert a.td3 and not AgentConfig().td3
    p.write_text("""
[experiments.td3]
steps = 1000
agent = { twin_critics = true, policy_delay = 0, target_noise = -1 }
""")
    with pytest.raises(ConfigError) as e:
        load_experiments(p, check_tracks=False)
    probs = {pr.key: str(pr) for pr in e.value.problems}
    assert set(probs) == {"agent.policy_delay", "agent.target_noise"}
    assert "greater than or equal to 1 (got 0)" in probs["agent.policy_delay"]
    assert "greater than or equal to 0 (got -1)" in probs["agent.target_noise"]


def test_noise_errors_and_broadcast() -> None:
    with pytest.raises(pydantic.ValidationError) as e:
        NoiseConfig(kind="pink")
    assert e.value.errors()[0]["loc"] == ("kind",)
    with pytest.raises(pydantic.ValidationError, match="must be >= 0"):
        NoiseConfig(sigma=[0.1, -0.2, 0.1])
    n = NoiseConfig(sigma=[0.2])
    assert n.per_dim("sigma", 3) == [0.2, 0.2, 0.2]
    with pytest.raises(ValueError, match="agent.noise.theta has 3 values"):
        n.per_dim("theta", 2)


def test_noise_scale_decays_linearly_to_floor() -> None:
    n = NoiseConfig(decay_steps=100, floor=0.2)
    assert n.scale(0) == 1.0
    assert n.scale(50) == pytest.approx(0.6)
    assert n.scale(100) == pytest.approx(0.2) and n.scale(10_000) == pytest.approx(0.2)
    assert NoiseConfig(decay_steps=0, floor=0.5).scale(0) == 0.5


def test_noise_floor_per_action_dim() -> None:
    n = NoiseConfig(decay_steps=100, floor=[0.3, 0.3, 1.0])
    assert n.floors(3) == [0.3, 0.3, 1.0] and NoiseConfig(floor=0.2).floors(3) == [0.2] * 3
    assert [n.scale(50, f) for f in n.floors(3)] == pytest.approx([0.65, 0.65, 1.0])
    assert [n.scale(10_000, f) for f in n.floors(3)] == pytest.approx([0.3, 0.3, 1.0])
    with pytest.raises(ValueError, match="per action dim"):
        n.scale(0)  # one number asked of a per-dim floor: which dim is unknown
    with pytest.raises(pydantic.ValidationError, match="less than or equal to 1"):
        NoiseConfig(floor=[0.3, 1.5, 1.0])
    with pytest.raises(ValueError, match="agent.noise.floor has 2 values"):
        NoiseConfig(floor=[0.3, 1.0]).floors(3)
    # a single-number floor keeps its JSON form, so the runs recorded before keep their hash
    assert NoiseConfig(floor=0.3).model_dump(mode="json")["floor"] == 0.3


def test_noise_floor_per_dim_from_an_experiments_file(tmp_path: Path) -> None:
    p = tmp_path / "exp.toml"
    p.write_text("""
[experiments.brake]
steps = 1000
agent.noise = { floor = [0.3, 0.3, 1.0] }
""")
    (run,) = load_experiments(p, check_tracks=False).get("brake").runs()
    assert run.config.agent.noise.floor == [0.3, 0.3, 1.0]
    p.write_text("""
[experiments.brake]
steps = 1000
agent.noise = { floor = [0.3, 1.0] }
""")
    with pytest.raises(ConfigError, match=r"agent.noise.floor has 2 values; pedals = 'separate' "
                                          r"makes the action \(steer, accel, brake\): give 1 or 3"):
        load_experiments(p, check_tracks=False)


def torcs_actor(**kw: object) -> Actor:
    return Actor(29, ("tanh", "sigmoid", "sigmoid"), [-1, 0, 0], [1, 1, 1], **kw)  # type: ignore[arg-type]


def test_actor_architecture_and_bounds() -> None:
    torch.manual_seed(0)
    a = torcs_actor()
    lin = [m for m in a.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in lin] == [(29, 300), (300, 400), (400, 3)]
    assert sum(isinstance(m, torch.nn.LayerNorm) for m in a.modules()) == 2
    assert a.out.weight.abs().max() <= 3e-3 and a.out.bias.abs().max() <= 3e-3
    # near-zero init: steer ~ tanh(0) = 0, accel/brake ~ sigmoid(0) = 0.5
    y = a(torch.randn(5, 29))
    np.testing.assert_allclose(y.mean(0).detach().numpy(), [0.0, 0.5, 0.5], atol=0.02)
    # saturating pre-activations land exactly on the bounds of each dim
    with torch.no_grad():
        a.out.bias.copy_(torch.tensor([1e3, -1e3, 1e3]))
        a.out.weight.zero_()
    np.testing.assert_allclose(a(torch.zeros(1, 29))[0].detach().numpy(), [1.0, 0.0, 1.0])
    # sigmoid outputs are sigmoids: check one interior point
    with torch.no_grad():
        a.out.bias.copy_(torch.tensor([0.3, 0.7, -1.2]))
    out = a(torch.zeros(1, 29))[0].detach()
    np.testing.assert_allclose(out.numpy(), [np.tanh(0.3), 1 / (1 + np.exp(-0.7)),
                                             1 / (1 + np.exp(1.2))], rtol=1e-5)


def test_critic_one_output_actions_join_second_layer() -> None:
    c = Critic(29, 3)
    assert (c.l1.in_features, c.l1.out_features) == (29, 300)
    assert (c.l2.in_features, c.l2.out_features) == (303, 600)
    assert (c.out.in_features, c.out.out_features) == (600, 1)
    assert c.out.weight.abs().max() <= 3e-3
    assert c(torch.randn(7, 29), torch.rand(7, 3)).shape == (7, 1)


@pytest.mark.parametrize("norm", ["layer", "batch", "none"])
@pytest.mark.parametrize("activation", ["relu", "selu", "tanh", "elu"])
def test_network_variants(norm: str, activation: str) -> None:
    a = torcs_actor(hidden=[64, 32], norm=norm, activation=activation, final_init=1e-2)
    assert a.out.weight.abs().max() <= 1e-2
    a.eval()
    y = a(torch.randn(1, 29))  # a single sample works in eval mode for every norm
    assert y.shape == (1, 3) and torch.all(y[:, 1:] >= 0) and torch.all(y.abs() <= 1)
    c = Critic(29, 3, [64, 32, 16], activation=activation)
    assert c(torch.randn(4, 29), torch.rand(4, 3)).shape == (4, 1)


@pytest.mark.parametrize("data,digest", HASHES_BEFORE_TD3)
def test_pedals_at_the_default_keep_the_config_hash(data: dict, digest: str) -> None:
    assert RunConfig.model_validate({**data, "pedals": "separate"}).config_hash() == digest
    noise = {"theta": [0.6, 0.15], "mu": [0.0, 0.3], "sigma": [0.3, 0.15]}
    one = RunConfig.model_validate({**data, "pedals": "one",
                                    "agent": {**data.get("agent", {}), "noise": noise}})
    assert one.config_hash() != digest


def test_one_pedal_from_an_experiments_file(tmp_path: Path) -> None:
    p = tmp_path / "exp.toml"
    p.write_text("""
[experiments.pedal]
steps = 1000
pedals = "one"
agent.noise = { theta = [0.6, 0.15], mu = [0.0, 0.3], sigma = [0.3, 0.15] }
""")
    (run,) = load_experiments(p, check_tracks=False).get("pedal").runs()
    assert run.config.pedals == "one" and run.config.agent.noise.mu == [0.0, 0.3]
    # the paper's noise has three values (steer, accel, brake): the error says what to give
    p.write_text("""
[experiments.pedal]
steps = 1000
pedals = "one"
""")
    with pytest.raises(ConfigError, match=r"agent.noise.theta has 3 values; pedals = 'one' "
                                          r"makes the action \(steer, pedal\): give 1 or 2"):
        load_experiments(p, check_tracks=False)
    p.write_text("""
[experiments.pedal]
steps = 1000
pedals = "both"
""")
    with pytest.raises(ConfigError) as e:
        load_experiments(p, check_tracks=False)
    assert "pedals" in str(e.value) and "'separate' or 'one'" in str(e.value)


def test_action_layouts() -> None:
    from torcs_lab.common.control import action_layout, split_pedal

    sep, one = action_layout("separate"), action_layout("one")
    assert (sep.dim, sep.activations) == (3, ("tanh", "sigmoid", "sigmoid"))
    assert (one.names, one.low, one.high, one.activations) == \
        (("steer", "pedal"), (-1.0, -1.0), (1.0, 1.0), ("tanh", "tanh"))
    assert split_pedal(0.7) == (0.7, 0.0) and split_pedal(-0.4) == (0.0, 0.4)
    assert split_pedal(0.0) == (0.0, 0.0)
    with pytest.raises(ValueError, match="allowed: separate, one"):
        action_layout("both")


def test_steer_scale_is_full_up_to_the_speed_then_falls_with_its_square() -> None:
    from torcs_lab.common.control import steer_scale

    assert steer_scale(250.0, None) == 1.0
    assert steer_scale(40.0, 60.0) == 1.0 and steer_scale(-60.0, 60.0) == 1.0
    assert steer_scale(120.0, 60.0) == pytest.approx(0.25)
    assert steer_scale(-180.0, 60.0) == pytest.approx(1 / 9)  # reversing: by the magnitude


@pytest.mark.parametrize("data,digest", HASHES_BEFORE_TD3)
def test_n_step_steering_limit_and_inverting_gradients_at_their_defaults_keep_the_config_hash(
        data: dict, digest: str) -> None:
    agent = data.get("agent", {})
    same = RunConfig.model_validate({**data, "full_lock_kmh": None,
                                     "agent": {**agent, "n_step": 1,
                                               "inverting_gradients": False}})
    assert same.config_hash() == digest
    for changed in ({**data, "full_lock_kmh": 60.0}, {**data, "agent": {**agent, "n_step": 3}},
                    {**data, "agent": {**agent, "inverting_gradients": True}}):
        assert RunConfig.model_validate(changed).config_hash() != digest
    for bad in ({"full_lock_kmh": 0}, {"agent": {"n_step": 0}}):
        with pytest.raises(ValueError):
            RunConfig.model_validate(bad)


def test_limited_accel_cuts_the_throttle_at_and_above_the_limit() -> None:
    from torcs_lab.common.control import limited_accel

    assert limited_accel(0.8, 250.0, None) == 0.8  # no limit: the paper's car
    assert limited_accel(0.8, 79.9, 80.0) == 0.8 and limited_accel(0.0, 10.0, 80.0) == 0.0
    assert limited_accel(0.8, 80.0, 80.0) == 0.0 and limited_accel(1.0, 130.0, 80.0) == 0.0
    assert limited_accel(0.5, -30.0, 20.0) == 0.5  # the forward speed: reversing is below it


def test_speed_limit_is_a_positive_number_or_schedule() -> None:
    from torcs_lab.common.config import LinearSchedule, StepwiseSchedule

    assert RunConfig().speed_limit_kmh is None and RunConfig().speed_limit_at(5, 10**6) is None
    assert RunConfig().final_speed_limit() is None
    const = RunConfig(speed_limit_kmh=100)
    assert const.speed_limit_kmh == 100.0 and const.speed_limit_at(0, 0) == 100.0
    assert const.final_speed_limit() == 100.0
    marks = [[0, 80.0], [60_000, 100.0], [90_000, 120.0]]
    steps = RunConfig(steps=300_000, speed_limit_kmh={"kind": "stepwise", "per": "step",
                                                      "steps": marks})
    assert isinstance(steps.speed_limit_kmh, StepwiseSchedule)
    # per step: the episode number does not matter, the step where it starts does
    assert [steps.speed_limit_at(7, s) for s in (0, 59_999, 60_000, 89_999, 90_000, 10**6)] == \
        [80.0, 80.0, 100.0, 100.0, 120.0, 120.0]
    assert steps.final_speed_limit() == 120.0
    linear = RunConfig(speed_limit_kmh={"kind": "linear", "start": 60.0, "end": 160.0,
                                        "episodes": 100})
    assert isinstance(linear.speed_limit_kmh, LinearSchedule)
    assert linear.speed_limit_at(50, 0) == pytest.approx(110.0)
    assert linear.final_speed_limit() == 160.0
    for bad, where in ((0, "speed_limit_kmh = 0.0"), (-20.0, "speed_limit_kmh = -20.0"),
                       (float("nan"), "speed_limit_kmh = nan"),
                       ({"kind": "linear", "start": 80.0, "end": 0.0, "episodes": 10},
                        "speed_limit_kmh end = 0.0"),
                       ({"kind": "stepwise", "steps": [[0, 80.0], [10, -5.0]]},
                        r"speed_limit_kmh steps\[1\] \(at 10\) = -5.0")):
        with pytest.raises(pydantic.ValidationError, match=where) as e:
            RunConfig(speed_limit_kmh=bad)
        assert [err["loc"][0] for err in e.value.errors()] == ["speed_limit_kmh"]


def test_an_earned_speed_limit_is_judged_by_its_rule() -> None:
    from torcs_lab.common.config import EarnedSpeedLimit

    cfg = RunConfig(speed_limit_kmh={"kind": "earned", "start": 80.0, "max": 100.0})
    rule = cfg.speed_limit_kmh
    assert isinstance(rule, EarnedSpeedLimit)
    assert (rule.step_kmh, rule.episodes, rule.raise_below, rule.lower_above,
            rule.min_speed_share) == (10.0, 10, 0.2, 0.5, 0.6)
    # before any episode (and what a config alone can say): its start
    assert cfg.speed_limit_at(0, 0) == cfg.speed_limit_at(99, 10**6) == 80.0
    assert cfg.final_speed_limit() == 80.0
    # 2 of 10 off the road at 60 km/h under 90: raised; at 50 km/h (not using it): held
    assert rule.judge(90.0, 2, 10, 60.0) == 100.0 and rule.judge(90.0, 2, 10, 50.0) == 90.0
    assert rule.judge(100.0, 0, 10, 95.0) == 100.0  # at max
    assert rule.judge(90.0, 3, 10, 85.0) == 90.0  # between the shares: held
    assert rule.judge(90.0, 5, 10, 85.0) == 80.0 and rule.judge(80.0, 9, 10, 70.0) == 80.0
    for bad, where in (({"start": 80.0, "max": 60.0}, "max = 60.0 is below start = 80.0"),
                       ({"start": 80.0, "max": 90.0, "raise_below": 0.5, "lower_above": 0.5},
                        "lower_above = 0.5 must be above raise_below = 0.5"),
                       ({"start": 0.0, "max": 90.0}, "start"),
                       ({"start": 80.0, "max": 90.0, "episodes": 0}, "episodes"),
                       ({"start": 80.0, "max": 90.0, "speed": 3}, "speed")):
        with pytest.raises(pydantic.ValidationError, match=where):
            RunConfig(speed_limit_kmh={"kind": "earned", **bad})


@pytest.mark.parametrize("data,digest", HASHES_BEFORE_TD3)
def test_speed_limit_at_its_default_keeps_the_config_hash(data: dict, digest: str) -> None:
    c = RunConfig.model_validate(data)
    assert "speed_limit_kmh" not in c.to_json() and "speed_limit_kmh" in c.model_dump()
    assert RunConfig.model_validate({**data, "speed_limit_kmh": None}).config_hash() == digest
    for limit in (120.0, {"kind": "stepwise", "per": "step", "steps": [[0, 80.0], [100, 90.0]]}):
        assert RunConfig.model_validate({**data, "speed_limit_kmh": limit}).config_hash() != \
            digest


def test_a_speed_limit_from_an_experiments_file(tmp_path: Path) -> None:
    p = tmp_path / "exp.toml"
    p.write_text("""
[experiments.limit]
steps = 1000
speed_limit_kmh = { kind = "stepwise", per = "step", steps = [[0, 80.0], [500, 100.0]] }
""")
    (run,) = load_experiments(p, check_tracks=False).get("limit").runs()
    assert [run.config.speed_limit_at(0, s) for s in (0, 499, 500)] == [80.0, 80.0, 100.0]
    p.write_text("""
[experiments.limit]
steps = 1000
speed_limit_kmh = 0.0
""")
    with pytest.raises(ConfigError, match="speed_limit_kmh"):
        load_experiments(p, check_tracks=False)
