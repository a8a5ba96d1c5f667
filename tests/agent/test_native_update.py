"""The native DDPG update (``torcs_lab.agent.native``, built by ``make native``): the same
update as the autograd reference and the Python fused update, the floor's list of products,
acting through it, checkpoints across backends, the fallbacks.

Skipped where the extension is not built (then the agent runs the Python fused update, which
test_ddpg.py covers).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from test_ddpg import HIGH, LOW, OBS, StandInEnv, grads, make_agent, run, small_config

from torcs_lab.agent import DDPGAgent, native
from torcs_lab.agent.bench import _filled_agent
from torcs_lab.agent.products import WGRAD_BLOCK_FLOATS, update_products
from torcs_lab.common.config import AgentConfig, NoiseConfig
from torcs_lab.common.control import OUTPUT_ACTIVATIONS

MOD = native.load()
needs_native = pytest.mark.skipif(MOD is None, reason=f"native update: {native.status()[1]}")


def _metrics(ms: list[dict[str, float]]) -> np.ndarray:
    return np.array([[m["critic_loss"], m["actor_loss"], m["q_mean"]] for m in ms])


def _flat_params(agent: DDPGAgent) -> torch.Tensor:
    nets = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    return torch.cat([p.detach().reshape(-1) for n in nets for p in n.parameters()])


def _assert_same_run(a: DDPGAgent, b: DDPGAgent, steps: int, seed: int = 0) -> None:
    _, ma, _ = run(a, StandInEnv(seed), steps)
    _, mb, _ = run(b, StandInEnv(seed), steps)
    assert len(ma) == len(mb) > 0
    np.testing.assert_allclose(_metrics(ma), _metrics(mb), rtol=2e-4, atol=1e-6)
    np.testing.assert_allclose(_flat_params(a), _flat_params(b), rtol=1e-4, atol=1e-6)


@needs_native
@pytest.mark.parametrize("batch", [32, 64, 256])
@pytest.mark.parametrize("norm", ["layer", "none"])
@pytest.mark.parametrize("activation", ["relu", "selu", "tanh", "elu"])
def test_native_matches_autograd(activation: str, norm: str, batch: int) -> None:
    """Losses of every update and all four networks afterwards agree with the autograd
    reference to float rounding; three critic layers cover the layers past the action's."""
    cfg = small_config(activation=activation, norm=norm, actor_hidden=[48, 40],
                       critic_hidden=[48, 40, 24], batch_size=batch, buffer_size=2000,
                       warmup_steps=batch, weight_decay=1e-2, tau=0.05)
    native_agent = make_agent(cfg, impl="native")
    assert native_agent.update_backend == "native"
    _assert_same_run(native_agent, make_agent(cfg, impl="autograd"), batch + 40)


@needs_native
@pytest.mark.parametrize(("penalty", "invert"), [(0.0, False), (0.1, False), (0.0, True)])
def test_native_matches_autograd_on_the_papers_networks(penalty: float, invert: bool) -> None:
    cfg = AgentConfig(batch_size=32, buffer_size=500, warmup_steps=32, preact_penalty=penalty,
                      inverting_gradients=invert)
    kw = dict(output_activations=OUTPUT_ACTIVATIONS, seed=1)
    a = DDPGAgent(OBS, LOW, HIGH, cfg, update_impl="native", **kw)
    b = DDPGAgent(OBS, LOW, HIGH, cfg, update_impl="autograd", **kw)
    _assert_same_run(a, b, 60)


@needs_native
def test_native_gradients_are_the_python_updates() -> None:
    """One update from the same state: the flat gradient buffers of both fused backends."""
    cfg = small_config(warmup_steps=0, norm="layer", critic_hidden=[32, 24, 16])
    agents = [make_agent(cfg, impl=impl) for impl in ("native", "python")]
    for agent in agents:
        assert agent._fused is not None
        agent._fused.keep_grads()  # the native update keeps weight gradients in cache only
        run(agent, StandInEnv(2), 30)
    for net in ("actor", "critic"):
        for g_n, g_p in zip(grads(agents[0], getattr(agents[0], net)),
                            grads(agents[1], getattr(agents[1], net)), strict=True):
            torch.testing.assert_close(g_n, g_p, rtol=1e-4, atol=1e-6)


@needs_native
def test_the_floor_lists_exactly_the_updates_products() -> None:
    """``update_products`` is what the native update multiplies (its own log of products,
    in order, with the strides), and its FLOPs are what torch's FLOP counter counts for
    the Python fused update (the same products in torch ops)."""
    from torch.utils.flop_counter import FlopCounterMode

    for batch, hidden in ((32, ([300, 400], [300, 600])), (5, ([16, 12, 8], [20, 14, 6]))):
        cfg = AgentConfig(batch_size=batch, buffer_size=64, warmup_steps=0,
                          actor_hidden=hidden[0], critic_hidden=hidden[1])
        ours = DDPGAgent(29, LOW, HIGH, cfg, update_impl="native")
        for i in range(64):
            ours.observe(np.full(29, i / 64, np.float32), HIGH / 2, 1.0,
                         np.zeros(29, np.float32), False, False)
        products = update_products(29, 3, hidden[0], hidden[1], batch)
        fused = ours._fused
        assert fused is not None
        fused._native.set_recording(True)  # type: ignore[attr-defined]
        b = ours.buffer.sample(ours._gen)
        fused._native.step_recorded(b.obs, b.action, b.reward, b.next_obs,  # type: ignore[attr-defined]
                                    b.terminated, 1, 1)
        assert [tuple(p) for p in fused._native.products()] == [p[:8] for p in products]  # type: ignore[attr-defined]
        py = DDPGAgent(29, LOW, HIGH, cfg, update_impl="python")
        py.buffer.load_state_dict(ours.buffer.state_dict())
        with FlopCounterMode(display=False) as counter:
            py.update()
        assert counter.get_total_flops() == sum(p.flops for p in products)
    paper = update_products(29, 3, [300, 400], [300, 600], 32)
    assert len(paper) == 45 and sum(p.flops for p in paper) == 93_331_200
    assert MOD.WGRAD_BLOCK_FLOATS == WGRAD_BLOCK_FLOATS


@needs_native
def test_native_matmul_is_torch_mm() -> None:
    gen = torch.Generator().manual_seed(0)
    a, b = torch.randn(32, 303, generator=gen), torch.randn(600, 303, generator=gen)
    torch.testing.assert_close(MOD.matmul(a, b, False, True), a @ b.t())
    g = torch.randn(32, 600, generator=gen)
    torch.testing.assert_close(MOD.matmul(g, a, True, False), g.t() @ a)
    torch.testing.assert_close(MOD.matmul(g, b, False, False), g @ b)


@needs_native
def test_the_aten_gemm_fallback_gives_the_same_update() -> None:
    """Without MKL's sgemm_ (another torch build), the products go through at::mm_out."""
    cfg = small_config(critic_hidden=[32, 24, 16])
    ref = make_agent(cfg, impl="native")
    _, m_ref, _ = run(ref, StandInEnv(0), 70)
    MOD.use_aten_gemm(True)
    try:
        assert MOD.gemm_backend() == "aten"
        other = make_agent(cfg, impl="native")
        _, m_aten, _ = run(other, StandInEnv(0), 70)
    finally:
        MOD.use_aten_gemm(False)
    assert MOD.gemm_backend() == "sgemm_"
    np.testing.assert_allclose(_metrics(m_ref), _metrics(m_aten), rtol=1e-5, atol=1e-7)


@needs_native
@pytest.mark.parametrize("kind", ["ou", "param"])
def test_acting_through_the_native_backend(kind: str) -> None:
    """act() runs the actor (or the parameter-noise actor) natively: same actions as the
    torch module's forward."""
    cfg = small_config(noise=NoiseConfig(kind=kind, sigma=[0.2], param_adapt_every=5))
    agent = make_agent(cfg, impl="native")
    run(agent, StandInEnv(0), 80)
    x = np.linspace(-1, 1, OBS).astype(np.float32)
    with torch.no_grad():
        ref = agent.actor(torch.from_numpy(x)[None])[0].numpy()
    np.testing.assert_allclose(agent.act(x, explore=False), np.clip(ref, LOW, HIGH), atol=1e-6)
    if kind == "param":
        assert agent._perturbed is not None
        with torch.no_grad():
            pert = agent._perturbed(torch.from_numpy(x)[None])[0].numpy()
        np.testing.assert_allclose(agent.act(x, explore=True), np.clip(pert, LOW, HIGH),
                                   atol=1e-6)


@needs_native
@pytest.mark.parametrize(("saver", "loader"), [("native", "python"), ("python", "native")])
def test_checkpoints_move_between_backends(tmp_path: Path, saver: str, loader: str,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """Both backends keep the same flat buffers and optimiser state: a checkpoint of one
    continues on the other (to float rounding; bitwise on the same backend: test_ddpg)."""
    agent = make_agent(small_config(), seed=2, impl=saver)
    env = StandInEnv(4)
    _, _, state = run(agent, env, 60)  # the save falls in the middle of an episode
    agent.save(tmp_path / "a.pt", include_replay=True)
    env_at_save, state_at_save = copy.deepcopy(env), copy.deepcopy(state)
    _, m_ref, _ = run(agent, env, 40, state)

    if loader == "python":
        monkeypatch.setenv("TORCS_LAB_NATIVE", "0")
    native.reset()
    try:
        loaded = DDPGAgent.load(tmp_path / "a.pt")
    finally:
        monkeypatch.delenv("TORCS_LAB_NATIVE", raising=False)
        native.reset()
    assert loaded.update_backend == loader
    _, m_loaded, _ = run(loaded, env_at_save, 40, state_at_save)
    np.testing.assert_allclose(_metrics(m_loaded), _metrics(m_ref), rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(_flat_params(loaded), _flat_params(agent), rtol=1e-3, atol=1e-6)


@needs_native
def test_native_off_switch_and_status(monkeypatch: pytest.MonkeyPatch) -> None:
    ok, detail = native.status()
    assert ok and "sgemm_" in detail
    monkeypatch.setenv("TORCS_LAB_NATIVE", "0")
    native.reset()
    try:
        assert make_agent().update_backend == "python"
        with pytest.raises(RuntimeError, match="TORCS_LAB_NATIVE=0"):
            make_agent(impl="native")
    finally:
        monkeypatch.delenv("TORCS_LAB_NATIVE")
        native.reset()
    assert make_agent().update_backend == "native"
    assert make_agent(impl="python").update_backend == "python"
    assert make_agent(small_config(norm="batch")).update_backend == "autograd"


def test_a_stale_build_is_refused(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A module built from other sources or for another torch is not loaded."""
    monkeypatch.setenv("TORCS_LAB_CACHE", str(tmp_path))
    monkeypatch.delenv("TORCS_LAB_NATIVE", raising=False)
    native.reset()
    try:
        ok, why = native.status()
        assert not ok and "not built" in why and "make native" in why
        folder = tmp_path / "agent"
        folder.mkdir()
        native.module_path().write_bytes(b"not a module")
        (folder / "_ddpgnative.build").write_text("torch=0.0.1\nsources=abc\n")
        native.reset()
        ok, why = native.status()
        assert not ok and "built for torch 0.0.1" in why
        (folder / "_ddpgnative.build").write_text(f"torch={torch.__version__}\nsources=abc\n")
        native.reset()
        ok, why = native.status()
        assert not ok and "older than ddpg_update.cpp" in why
        assert make_agent().update_backend == "python"
    finally:
        monkeypatch.undo()
        native.reset()


@needs_native
def test_native_update_on_two_threads() -> None:
    """With two intra-op threads (MKL threads, Adam tasks, weight-gradient blocks per thread)
    the update is the one-thread update to float rounding."""
    cfg = AgentConfig(batch_size=32, buffer_size=400, warmup_steps=32)
    kw = dict(output_activations=OUTPUT_ACTIVATIONS, seed=4, update_impl="native")
    one = DDPGAgent(OBS, LOW, HIGH, cfg, **kw)
    _, m_one, _ = run(one, StandInEnv(5), 50)
    torch.set_num_threads(2)  # the conftest fixture puts 1 back
    two = DDPGAgent(OBS, LOW, HIGH, cfg, **kw)
    _, m_two, _ = run(two, StandInEnv(5), 50)
    np.testing.assert_allclose(_metrics(m_two), _metrics(m_one), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(_flat_params(two), _flat_params(one), rtol=1e-4, atol=1e-6)


@needs_native
def test_batch_size_changes_reallocate() -> None:
    """The native buffers follow the batch it is given (bench: --batch)."""
    for batch in (32, 7):
        agent = _filled_agent(batch, 200, "native")
        ref = _filled_agent(batch, 200, "autograd")
        for _ in range(3):
            a, b = agent.update(), ref.update()
            assert a is not None and b is not None
            for k in a:
                assert a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_update_matches_cpu() -> None:
    """On CUDA the fused update runs in torch ops (the native one is CPU only): same maths."""
    cfg = small_config()
    gpu = DDPGAgent(OBS, LOW, HIGH, cfg, output_activations=OUTPUT_ACTIVATIONS, device="cuda")
    assert gpu.update_backend == "python"
    assert gpu.actor.out.weight.device.type == "cuda"
    cpu = make_agent(cfg, impl="python")
    _, m_gpu, _ = run(gpu, StandInEnv(0), 60)
    _, m_cpu, _ = run(cpu, StandInEnv(0), 60)
    np.testing.assert_allclose(_metrics(m_gpu), _metrics(m_cpu), rtol=1e-3, atol=1e-5)
