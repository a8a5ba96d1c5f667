"""DDPGAgent: API, TD target, policy-gradient step, soft updates, determinism, checkpoints.

The transitions come from a small stand-in dynamics (``StandInEnv``, a noisy linear system),
not from TORCS: these tests are about the learning rule, not the simulator.
"""

from __future__ import annotations

import copy
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from torcs_lab.agent import DDPGAgent, native
from torcs_lab.agent.fast_update import _grad_views
from torcs_lab.common.config import AgentConfig, NoiseConfig
from torcs_lab.common.control import OUTPUT_ACTIVATIONS

LOW = np.array([-1.0, 0.0, 0.0], np.float32)
HIGH = np.array([1.0, 1.0, 1.0], np.float32)
OBS = 6


class StandInEnv:
    """Stand-in for an env: x' = 0.9 x + B a + noise; reward -|x|^2; episodes of 25 steps."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.B = self.rng.standard_normal((OBS, 3)).astype(np.float32) * 0.3
        self.t = 0
        self.x = np.zeros(OBS, np.float32)

    def reset(self) -> np.ndarray:
        self.t = 0
        self.x = self.rng.standard_normal(OBS).astype(np.float32)
        return self.x.copy()

    def step(self, a: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        self.t += 1
        self.x = (0.9 * self.x + self.B @ a + 0.05 * self.rng.standard_normal(OBS)).astype(
            np.float32)
        r = -float(self.x @ self.x)
        terminated = bool(abs(self.x).max() > 4.0)
        return self.x.copy(), r, terminated, (not terminated and self.t >= 25)


def small_config(**kw: object) -> AgentConfig:
    base: dict[str, object] = dict(actor_hidden=[32, 24], critic_hidden=[32, 24], batch_size=16,
                                   buffer_size=500, warmup_steps=40, tau=0.01)
    base.update(kw)
    return AgentConfig(**base)  # type: ignore[arg-type]


def make_agent(cfg: AgentConfig | None = None, seed: int = 0, impl: str = "fused") -> DDPGAgent:
    return DDPGAgent(OBS, LOW, HIGH, cfg or small_config(),
                     output_activations=OUTPUT_ACTIVATIONS, seed=seed, update_impl=impl)


def grads(agent: DDPGAgent, net: torch.nn.Module) -> list[torch.Tensor]:
    """The gradients of the last update: .grad (autograd) or the flat buffer (fused)."""
    if agent._fused is None:
        return [p.grad for p in net.parameters()]
    f = agent._fused
    flat = f.actor_grad if net is agent.actor else f.critic_grad
    return list(_grad_views(net, flat).values())


def run(agent: DDPGAgent, env: StandInEnv, steps: int, state: dict | None = None
        ) -> tuple[list[np.ndarray], list[dict[str, float]], dict]:
    """Drive ``steps`` env steps; ``state`` carries the episode in flight across calls."""
    if state is None:
        state = {"obs": env.reset()}
        agent.episode_start()
    actions, metrics = [], []
    obs = state["obs"]
    for _ in range(steps):
        a = agent.act(obs)
        nxt, r, term, trunc = env.step(a)
        agent.observe(obs, a, r, nxt, term, trunc)
        m = agent.update()
        actions.append(a)
        if m is not None:
            metrics.append(m)
        obs = nxt
        if term or trunc:
            obs = env.reset()
            agent.episode_start()
    state["obs"] = obs
    return actions, metrics, state


def test_act_observe_update_api() -> None:
    agent = make_agent()
    env = StandInEnv(0)
    obs = env.reset()
    a = agent.act(obs)
    assert a.shape == (3,) and a.dtype == np.float32
    assert np.all(a >= LOW) and np.all(a <= HIGH)
    assert agent.update() is None  # empty buffer / warm-up
    actions, metrics, _ = run(agent, env, 60)
    assert agent.total_steps == 60
    assert agent.updates == len(metrics) == 60 - 40 + 1
    assert set(metrics[-1]) == {"critic_loss", "actor_loss", "q_mean"}
    assert all(np.isfinite(v) for v in metrics[-1].values())
    det = agent.act(obs, explore=False)
    assert np.array_equal(det, agent.act(obs, explore=False))


def test_actions_are_clipped_before_env_and_buffer() -> None:
    cfg = small_config(noise=NoiseConfig(kind="gaussian", sigma=[5.0], decay_steps=0, floor=1.0))
    agent = make_agent(cfg)
    obs = np.zeros(OBS, np.float32)
    acts = np.array([agent.act(obs) for _ in range(200)])
    assert acts.min(0).tolist() == LOW.tolist() and acts.max(0).tolist() == HIGH.tolist()
    agent.observe(obs, np.array([7.0, -3.0, 0.5]), 0.0, obs, False, False)
    assert agent.buffer._np["action"][0].tolist() == [1.0, 0.0, 0.5]


def test_noise_floor_per_dim_keeps_one_dims_noise_at_full_scale() -> None:
    """A per-dim floor: after the decay the steer and throttle noise is at its floor and the
    brake's at full scale, each dim's noise exactly ``scale * sample`` of the same process."""
    floors = [0.3, 0.3, 1.0]
    cfg = small_config(noise=NoiseConfig(kind="gaussian", sigma=[0.1], decay_steps=10,
                                          floor=floors))
    agent, twin = make_agent(cfg), make_agent(cfg)
    assert agent.noise_scale().tolist() == [1.0, 1.0, 1.0]
    agent.total_steps = twin.total_steps = 10_000
    assert agent.noise_scale().tolist() == pytest.approx(floors)
    obs = np.full(OBS, 0.1, np.float32)
    mean = agent.act(obs, explore=False)
    noisy = np.array([agent.act(obs) for _ in range(400)])
    raw = np.array([twin.noise.sample() for _ in range(400)])  # the same rng: the same draws
    expect = np.clip(mean + np.asarray(floors) * raw, LOW, HIGH).astype(np.float32)
    assert np.allclose(noisy, expect, atol=1e-6)


def _batch_and_pre_update_nets(agent: DDPGAgent):
    """The minibatch the next update() will draw, and copies of the nets before it."""
    g = torch.Generator()
    g.set_state(agent._gen.get_state())
    b = agent.buffer.sample(g)
    b = copy.deepcopy(b)
    return b, copy.deepcopy(agent.actor), copy.deepcopy(agent.critic), \
        copy.deepcopy(agent.actor_target), copy.deepcopy(agent.critic_target)


@pytest.mark.parametrize("flag", ["terminated", "truncated"])
def test_td_target_bootstraps_through_truncation_not_termination(flag: str) -> None:
    cfg = small_config(warmup_steps=0, gamma=0.9)
    agent = make_agent(cfg)
    rng = np.random.default_rng(0)
    for _ in range(50):
        agent.observe(rng.standard_normal(OBS).astype(np.float32), rng.random(3), rng.random(),
                      rng.standard_normal(OBS).astype(np.float32),
                      terminated=flag == "terminated", truncated=flag == "truncated")
    # move the critic away from its near-zero init so Q' matters
    with torch.no_grad():
        for net in (agent.critic, agent.critic_target):
            net.out.bias.fill_(5.0)
    b, actor, critic, actor_t, critic_t = _batch_and_pre_update_nets(agent)
    with torch.no_grad():
        q_next = critic_t(b.next_obs, actor_t(b.next_obs))
        bootstrap = 0.0 if flag == "terminated" else 1.0
        y = b.reward + 0.9 * bootstrap * q_next
        expected = torch.mean((critic(b.obs, b.action) - y) ** 2).item()
    m = agent.update()
    assert m is not None
    assert m["critic_loss"] == pytest.approx(expected, rel=1e-5)
    assert q_next.abs().min() > 1.0  # the two cases really differ


NATIVE = pytest.param("native", marks=pytest.mark.skipif(
    native.load() is None, reason=f"native update: {native.status()[1]}"))


def _n_step_episode(agent: DDPGAgent, steps: int, end: str) -> list[float]:
    """``steps`` transitions whose obs is the step index (next obs: index + 1), the last
    one ``end`` (``terminated`` or ``truncated``); returns the rewards."""
    rewards = [float(2 ** t) for t in range(steps)]
    agent.episode_start()
    for t, r in enumerate(rewards):
        last = t == steps - 1
        agent.observe(np.full(OBS, t, np.float32), np.zeros(3), r,
                      np.full(OBS, t + 1, np.float32), terminated=last and end == "terminated",
                      truncated=last and end == "truncated")
    return rewards


@pytest.mark.parametrize("end", ["terminated", "truncated"])
def test_n_step_rows_carry_n_discounted_rewards_and_the_state_n_steps_on(end: str) -> None:
    agent = make_agent(small_config(n_step=3, gamma=0.5))
    r = _n_step_episode(agent, 6, end)
    buf = agent.buffer
    stored = [(int(buf._np["obs"][i, 0]), float(buf._np["reward"][i, 0]),
               int(buf._np["next_obs"][i, 0]), bool(buf._np["terminated"][i, 0]))
              for i in range(len(buf))]
    full = [(t, r[t] + 0.5 * r[t + 1] + 0.25 * r[t + 2], t + 3, False) for t in range(4)]
    if end == "terminated":  # the last rows: the rewards up to the end, no bootstrap
        full[3] = (3, full[3][1], 6, True)
        full += [(4, r[4] + 0.5 * r[5], 6, True), (5, r[5], 6, True)]
    # truncated: rows 4 and 5 (fewer than 3 rewards before the cut) are dropped
    assert stored == full
    assert agent.total_steps == 6
    assert agent.bootstrap_gamma == pytest.approx(0.125)


def test_n_step_forgets_an_episode_cut_without_an_end() -> None:
    agent = make_agent(small_config(n_step=4))
    for _t in range(2):  # lost to a simulator error: never terminated nor truncated
        agent.observe(np.full(OBS, 9, np.float32), np.zeros(3), 1.0,
                      np.full(OBS, 9, np.float32), False, False)
    _n_step_episode(agent, 5, "truncated")
    assert len(agent.buffer) == 2
    assert sorted(agent.buffer._np["obs"][:2, 0].tolist()) == [0.0, 1.0]


@pytest.mark.parametrize("impl", [NATIVE, "python", "autograd"])
def test_n_step_target_bootstraps_with_gamma_to_the_n(impl: str) -> None:
    agent = make_agent(small_config(warmup_steps=0, gamma=0.9, n_step=2), impl=impl)
    rng = np.random.default_rng(0)
    for _ in range(60):
        agent.observe(rng.standard_normal(OBS).astype(np.float32), rng.random(3), rng.random(),
                      rng.standard_normal(OBS).astype(np.float32), False, False)
    with torch.no_grad():
        for net in (agent.critic, agent.critic_target):
            net.out.bias.fill_(5.0)
    b, actor, critic, actor_t, critic_t = _batch_and_pre_update_nets(agent)
    with torch.no_grad():
        y = b.reward + 0.81 * critic_t(b.next_obs, actor_t(b.next_obs))
        expected = torch.mean((critic(b.obs, b.action) - y) ** 2).item()
    m = agent.update()
    assert m is not None
    assert m["critic_loss"] == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize(("penalty", "invert"), [(0.0, False), (0.5, False), (0.0, True)])
@pytest.mark.parametrize("impl", [NATIVE, "python", "autograd"])
def test_actor_step_builds_no_critic_grads_and_targets_track_softly(impl: str,
                                                                    penalty: float,
                                                                    invert: bool) -> None:
    agent = make_agent(small_config(warmup_steps=0, tau=0.05, preact_penalty=penalty,
                                    inverting_gradients=invert), impl=impl)
    if invert:  # one output beyond its bound, where the inverted gradient turns back
        with torch.no_grad():
            agent.actor.out.bias[0] += 1.5
    if agent._fused is not None:
        agent._fused.keep_grads()  # the native update keeps weight gradients in cache only
    run(agent, StandInEnv(1), 30)
    b, actor, critic, actor_t, critic_t = _batch_and_pre_update_nets(agent)
    with torch.no_grad():
        y = b.reward + agent.config.gamma * (1 - b.terminated) * critic_t(b.next_obs,
                                                                             actor_t(b.next_obs))
    torch.mean((critic(b.obs, b.action) - y) ** 2).backward()
    agent.update()
    for p_ref, g, p in zip(critic.parameters(), grads(agent, agent.critic),
                           agent.critic.parameters(), strict=True):
        torch.testing.assert_close(g, p_ref.grad, rtol=1e-5, atol=1e-7)
        assert p.requires_grad
    # the actor's gradient is the deterministic policy gradient through the updated critic
    # (plus, with preact_penalty, that of the penalty on the tanh's arguments; with
    # inverting_gradients through InvertingClip)
    critic_new = copy.deepcopy(agent.critic)
    u = actor.pre_activation(b.obs)
    (-critic_new(b.obs, actor.bound(u)).mean() + penalty * (u * u).sum(1).mean()).backward()
    for p_ref, g in zip(actor.parameters(), grads(agent, agent.actor), strict=True):
        torch.testing.assert_close(g, p_ref.grad, rtol=1e-4, atol=1e-7)
    for old, new, online in ((actor_t, agent.actor_target, agent.actor),
                             (critic_t, agent.critic_target, agent.critic)):
        for po, pn, pon in zip(old.parameters(), new.parameters(), online.parameters(),
                               strict=True):
            torch.testing.assert_close(pn, 0.95 * po + 0.05 * pon, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("impl", [NATIVE, "python"])
@pytest.mark.parametrize("activation", ["relu", "selu", "tanh", "elu"])
@pytest.mark.parametrize("norm", ["layer", "none"])
def test_fused_update_matches_autograd(activation: str, norm: str, impl: str) -> None:
    cfg = small_config(activation=activation, norm=norm, actor_hidden=[32, 24, 16],
                       critic_hidden=[32, 24, 16], weight_decay=1e-2,
                       preact_penalty=0.01 if activation == "relu" else 0.0)
    _, m_fused, _ = run(make_agent(cfg, impl=impl), StandInEnv(0), 100)
    _, m_auto, _ = run(make_agent(cfg, impl="autograd"), StandInEnv(0), 100)
    assert len(m_fused) == len(m_auto) == 61
    for a, b in zip(m_fused, m_auto, strict=True):
        for k in a:
            assert a[k] == pytest.approx(b[k], rel=2e-3, abs=1e-5), k


@pytest.mark.parametrize("impl", [NATIVE, "python", "autograd"])
def test_preact_penalty_pulls_a_saturated_output_back(impl: str) -> None:
    """An output pushed deep into saturation (u ~ 12: tanh' ~ 1e-10) stays there under the
    paper's actor loss, whose gradient cannot reach it; with the penalty it comes back."""
    def saturated_u(penalty: float) -> tuple[float, float]:
        agent = make_agent(small_config(warmup_steps=32, actor_lr=1e-2, preact_penalty=penalty),
                           impl=impl)
        with torch.no_grad():
            agent.actor.out.bias[1] += 24.0  # u = 0.5 o for this [0, 1] output (sigmoid)
        x = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (64, OBS))
                             .astype(np.float32))
        before = agent.actor.pre_activation(x)[:, 1].mean().item()
        _, metrics, _ = run(agent, StandInEnv(0), 400)
        assert len(metrics) > 300
        return before, agent.actor.pre_activation(x)[:, 1].mean().item()

    before, plain = saturated_u(0.0)
    _, penalised = saturated_u(1.0)
    assert before > 10
    assert plain == pytest.approx(before, abs=0.5)
    assert penalised < before - 3


def test_inverting_clip_scales_and_turns_back_the_gradient() -> None:
    """Hausknecht & Stone's rule: a loss gradient g < 0 (raise the output) is scaled by
    (1 - u) / 2, g > 0 by (u + 1) / 2; beyond a bound it points back into the range."""
    from torcs_lab.agent.networks import InvertingClip

    u = torch.tensor([0.5, 0.5, 2.0, -3.0, 2.0], requires_grad=True)
    t = InvertingClip.apply(u)
    assert t.tolist() == [0.5, 0.5, 1.0, -1.0, 1.0]
    g = torch.tensor([-1.0, 1.0, -1.0, 1.0, 1.0])
    t.backward(g)
    assert u.grad is not None
    torch.testing.assert_close(u.grad, torch.tensor([-0.25, 0.75, 0.5, -1.0, 1.5]))


@pytest.mark.parametrize("impl", [NATIVE, "python", "autograd"])
def test_inverting_gradients_bring_an_out_of_range_output_back(impl: str) -> None:
    """The output pushed far past its bound, where a tanh stays saturated for good
    (``test_preact_penalty_pulls_a_saturated_output_back``), returns into the range."""
    agent = make_agent(small_config(warmup_steps=32, actor_lr=1e-2, inverting_gradients=True),
                       impl=impl)
    assert agent.output_activations == ["clip"] * 3
    with torch.no_grad():
        agent.actor.out.bias[1] += 12.0  # k = 1 for a clipped output: u = o
    x = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (64, OBS)).astype(np.float32))
    assert agent.actor.pre_activation(x)[:, 1].mean().item() > 10
    _, metrics, _ = run(agent, StandInEnv(0), 400)
    assert len(metrics) > 300
    u = agent.actor.pre_activation(x)[:, 1]
    assert u.mean().item() < 1.5
    a = agent.actor(x)
    assert (a >= torch.from_numpy(LOW)).all() and (a <= torch.from_numpy(HIGH)).all()


def test_same_seed_same_actions_and_losses() -> None:
    r1 = run(make_agent(seed=3), StandInEnv(0), 120)
    r2 = run(make_agent(seed=3), StandInEnv(0), 120)
    r3 = run(make_agent(seed=4), StandInEnv(0), 120)
    assert all(np.array_equal(a, b) for a, b in zip(r1[0], r2[0], strict=True))
    assert r1[1] == r2[1]
    assert r1[1] != r3[1]


def _params(agent: DDPGAgent) -> list[torch.Tensor]:
    nets = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    return [t for n in nets for t in n.state_dict().values()]


@pytest.mark.parametrize("kind", ["ou", "gaussian", "param"])
@pytest.mark.parametrize("norm", ["layer", "batch", "none"])
def test_checkpoint_resume_is_bitwise_exact(tmp_path: Path, kind: str, norm: str) -> None:
    cfg = small_config(norm=norm, noise=NoiseConfig(kind=kind, param_adapt_every=7))
    n, m = 70, 55  # the save falls in the middle of an episode
    ref = make_agent(cfg, seed=5)
    env_ref = StandInEnv(9)
    random.seed(1)
    np.random.seed(1)
    a_ref, l_ref, _ = run(ref, env_ref, n + m)

    first = make_agent(cfg, seed=5)
    env = StandInEnv(9)
    random.seed(1)
    np.random.seed(1)
    a1, l1, state = run(first, env, n)
    first.save(tmp_path / "ckpt.pt", include_replay=True)
    py_before, np_before = random.random(), np.random.random()
    random.seed(123)  # scramble the global RNGs: load must restore them
    np.random.seed(123)
    resumed = DDPGAgent.load(tmp_path / "ckpt.pt")
    assert (random.random(), np.random.random()) == (py_before, np_before)
    assert resumed.total_steps == n and resumed.updates == first.updates
    a2, l2, _ = run(resumed, env, m, state)

    assert all(np.array_equal(x, y) for x, y in zip(a_ref, a1 + a2, strict=True))
    assert l_ref == l1 + l2
    for x, y in zip(_params(ref), _params(resumed), strict=True):
        assert torch.equal(x, y)


def test_checkpoint_without_replay_keeps_weights(tmp_path: Path) -> None:
    agent = make_agent()
    run(agent, StandInEnv(0), 60)
    agent.save(tmp_path / "c.pt")
    loaded = DDPGAgent.load(tmp_path / "c.pt")
    assert len(loaded.buffer) == 0 and loaded.total_steps == 60
    obs = np.ones(OBS, np.float32)
    assert np.array_equal(agent.act(obs, explore=False), loaded.act(obs, explore=False))
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        DDPGAgent.load(tmp_path / "nope.pt")


@pytest.mark.parametrize("norm", ["layer", "batch", "none"])
@pytest.mark.parametrize("activation", ["relu", "selu", "tanh", "elu"])
@pytest.mark.parametrize("kind", ["ou", "gaussian", "param"])
def test_smoke_configs(norm: str, activation: str, kind: str) -> None:
    cfg = small_config(norm=norm, activation=activation, warmup_steps=20,
                       noise=NoiseConfig(kind=kind, sigma=[0.2], param_adapt_every=5))
    agent = make_agent(cfg)
    _, metrics, _ = run(agent, StandInEnv(0), 60)
    assert agent.updates == 41 and all(np.isfinite(list(m.values())).all() for m in metrics)
    if kind == "param":
        assert any("param_noise_std" in m for m in metrics)


def test_device_and_shape_errors() -> None:
    with pytest.raises(ValueError, match="device"):
        DDPGAgent(OBS, LOW, HIGH, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA"):
            DDPGAgent(OBS, LOW, HIGH, device="cuda")
    with pytest.raises(ValueError, match="output_activations"):
        DDPGAgent(OBS, LOW, HIGH, output_activations=("tanh",))
    with pytest.raises(ValueError, match="agent.noise.sigma has 2 values"):
        DDPGAgent(OBS, LOW, HIGH, AgentConfig(noise=NoiseConfig(sigma=[0.1, 0.2])))



@pytest.mark.parametrize("impl", ["autograd", "python", "native", "td3"])
def test_a_learning_rate_scale_is_the_scaled_learning_rates(impl: str) -> None:
    """``set_lr_scale(0.3)`` runs the updates exactly as an agent configured with 0.3 times
    both learning rates (on each update implementation; TD3's second critic too)."""
    if impl == "native" and native.load() is None:
        pytest.skip(f"native update: {native.status()[1]}")
    td3 = dict(twin_critics=True, policy_delay=2, target_noise=0.2) if impl == "td3" else {}
    impl_name = "autograd" if impl == "td3" else impl
    base = small_config(**td3)
    scaled = make_agent(base, impl=impl_name)
    scaled.set_lr_scale(0.3)
    configured = make_agent(small_config(actor_lr=base.actor_lr * 0.3,
                                         critic_lr=base.critic_lr * 0.3, **td3), impl=impl_name)
    plain = make_agent(base, impl=impl_name)
    runs = [run(a, StandInEnv(0), 90)[1] for a in (scaled, configured, plain)]
    assert len(runs[0]) > 0
    losses = [np.array([m["critic_loss"] for m in ms]) for ms in runs]
    np.testing.assert_allclose(losses[0], losses[1], rtol=1e-5, atol=1e-7)
    assert not np.allclose(losses[0], losses[2], rtol=1e-3)
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for p, q in zip(getattr(scaled, net).parameters(), getattr(configured, net).parameters(),
                        strict=True):
            torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="scale"):
        scaled.set_lr_scale(0.0)


@pytest.mark.parametrize("n_step", [1, 3])
def test_a_mirrored_replay_stores_each_row_and_its_mirror_image(n_step: int) -> None:
    from torcs_lab.agent.replay import ReplayMirror

    perm = np.arange(OBS)[::-1].copy()
    sign = np.where(np.arange(OBS) % 2 == 0, -1.0, 1.0).astype(np.float32)
    mirror = ReplayMirror(perm, sign, np.array([-1.0, 1.0, 1.0], np.float32))
    plain, mirrored = make_agent(small_config(n_step=n_step)), make_agent(small_config(
        n_step=n_step))
    mirrored.mirror = mirror
    run(plain, StandInEnv(0), 30)
    run(mirrored, StandInEnv(0), 30)
    p, m = plain.buffer.state_dict(), mirrored.buffer.state_dict()
    assert int(m["size"]) == 2 * int(p["size"]) > 0
    for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        torch.testing.assert_close(m[k][0::2], p[k])  # as driven, in order
    torch.testing.assert_close(m["obs"][1::2], p["obs"][:, perm] * torch.from_numpy(sign))
    torch.testing.assert_close(m["next_obs"][1::2],
                               p["next_obs"][:, perm] * torch.from_numpy(sign))
    torch.testing.assert_close(m["action"][1::2], p["action"] * torch.tensor([-1.0, 1, 1]))
    for k in ("reward", "terminated", "truncated"):
        torch.testing.assert_close(m[k][1::2], p[k])


@pytest.mark.parametrize("background", [False, True])
@pytest.mark.parametrize("impl", [NATIVE, "python", "autograd"])
def test_an_actor_average_is_a_readout_that_leaves_training_as_it_was(impl: str,
                                                                      background: bool) -> None:
    """With ``actor_average_updates`` the exploring actions, losses and networks are bitwise
    those of the same agent without it; ``act(explore=False)`` runs the weights' moving
    average, computed here by hand after each update."""
    n = 7
    averaged = make_agent(small_config(actor_average_updates=n), seed=2, impl=impl)
    plain = make_agent(small_config(), seed=2, impl=impl)
    assert averaged.policy is averaged.actor_average and plain.policy is plain.actor
    by_hand = [p.detach().clone() for p in averaged.actor.parameters()]
    obs_probe = np.linspace(-1, 1, OBS).astype(np.float32)
    env_a, env_p = StandInEnv(0), StandInEnv(0)
    for agent in (averaged, plain):
        agent.episode_start()
    obs_a, obs_p = env_a.reset(), env_p.reset()
    for _ in range(90):
        a, b = averaged.act(obs_a), plain.act(obs_p)
        assert np.array_equal(a, b)
        nxt_a, r, term, trunc = env_a.step(a)
        nxt_p, *_ = env_p.step(b)
        averaged.observe(obs_a, a, r, nxt_a, term, trunc)
        plain.observe(obs_p, b, r, nxt_p, term, trunc)
        ran = averaged.update(background=background)
        plain.update(background=background)
        averaged.settle()
        plain.settle()
        if ran is not None:
            for h, p in zip(by_hand, averaged.actor.parameters(), strict=True):
                h += (p.detach() - h) / n
        obs_a, obs_p = nxt_a, nxt_p
        if term or trunc:
            obs_a, obs_p = env_a.reset(), env_p.reset()
            averaged.episode_start()
            plain.episode_start()
    assert averaged.updates == plain.updates > 0
    for x, y in zip(_params(averaged), _params(plain), strict=True):
        assert torch.equal(x, y)
    for h, p in zip(by_hand, averaged.policy.parameters(), strict=True):
        torch.testing.assert_close(p.detach(), h, rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        expect = averaged.policy(torch.from_numpy(obs_probe)[None])[0].numpy()
        online = averaged.actor(torch.from_numpy(obs_probe)[None])[0].numpy()
    got = averaged.act(obs_probe, explore=False)
    np.testing.assert_allclose(got, np.clip(expect, LOW, HIGH), rtol=1e-5, atol=1e-6)
    assert not np.allclose(got, np.clip(online, LOW, HIGH), atol=1e-6)


def test_an_actor_average_is_saved_and_loaded(tmp_path: Path) -> None:
    agent = make_agent(small_config(actor_average_updates=5))
    run(agent, StandInEnv(0), 80)
    agent.save(tmp_path / "c.pt")
    loaded = DDPGAgent.load(tmp_path / "c.pt")
    assert loaded.actor_average is not None
    for p, q in zip(agent.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    obs = np.ones(OBS, np.float32)
    assert np.array_equal(agent.act(obs, explore=False), loaded.act(obs, explore=False))
    # a state without an average (an agent without the option) starts the average at its actor
    plain = make_agent(small_config())
    run(plain, StandInEnv(0), 80)
    averaged = make_agent(small_config(actor_average_updates=5))
    averaged.load_state_dict(plain.state_dict())
    assert averaged.actor_average is not None
    for p, q in zip(plain.actor.parameters(), averaged.actor_average.parameters(), strict=True):
        assert torch.equal(p, q)
    assert np.array_equal(plain.act(obs, explore=False), averaged.act(obs, explore=False))
    # the default config leaves the option out of the run's identity (old hashes hold)
    assert "actor_average_updates" not in AgentConfig().identity()
    assert AgentConfig(actor_average_updates=5).identity()["actor_average_updates"] == 5
