"""The DDPG agent (Lillicrap et al. 2015; paper section 2).

One ``update()`` is, on a uniform replay minibatch:

    y      = r + gamma * (1 - terminated) * Q'(s', mu'(s'))          (no gradient)
    L_Q    = mean((Q(s, a) - y)^2)                                    -> Adam step on Q
    L_mu   = -mean(Q(s, mu(s)))   (deterministic policy gradient)    -> Adam step on mu
    theta' = theta' + tau * (theta - theta')  for both target nets

A time-limit truncation still bootstraps (only ``terminated`` zeroes the next value). With
``AgentConfig.n_step`` = n > 1, ``r`` is the discounted sum of n rewards, ``s'`` the state n
steps on and ``gamma`` is ``gamma ** n`` (``observe`` assembles those rows). The
critic's parameters have ``requires_grad`` off during the actor step, so autograd only
propagates dQ/da through the critic and builds no critic weight gradients there.

TD3's options (``AgentConfig.twin_critics``, ``policy_delay``, ``target_noise``; Fujimoto
et al. 2018), each off by default, change this on the autograd update only:

    a'     = clip(mu'(s') + clip(N(0, target_noise), +-target_noise_clip), low, high)
    y      = r + gamma * (1 - terminated) * min(Q1'(s', a'), Q2'(s', a'))
    L_Qi   = mean((Qi(s, a) - y)^2)  for both critics                 -> Adam step on each
    every policy_delay-th update: the actor step on -mean(Q1(s, mu(s))), then all targets
"""

from __future__ import annotations

import contextlib
import copy
import os
import random
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torcs_lab.agent.fast_update import FlatAdam, FusedDDPGUpdate, flatten_parameters
from torcs_lab.agent.files import AgentFileError, fsync_dir, load_failure
from torcs_lab.agent.networks import Actor, Critic
from torcs_lab.agent.noise import GaussianNoise, OUNoise, ParamNoise
from torcs_lab.agent.replay import ReplayBuffer, ReplayMirror
from torcs_lab.common.config import AgentConfig

CHECKPOINT_FORMAT = 1
UPDATE_IMPLS = ("fused", "native", "python", "autograd")
"""``update_impl``: ``fused`` (hand-derived gradients; the native one-call backend where it is
built, else the Python one), ``native`` / ``python`` (that backend of ``fused``, no fallback),
``autograd`` (the torch.autograd reference)."""


def resolve_device(device: str) -> torch.device:
    """``cpu``, ``cuda`` (error when absent) or ``auto`` (cuda if available)."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        return torch.device("cpu")
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device = {device!r} but no CUDA device is available "
                             "(allowed: cpu, cuda, auto)")
        return torch.device(device)
    raise ValueError(f"device = {device!r}; allowed: cpu, cuda, auto")


def _fused_losses(values: torch.Tensor) -> dict[str, float]:
    """``update()``'s losses from the fused update's tensor([critic, actor, q_mean])."""
    return dict(zip(("critic_loss", "actor_loss", "q_mean"), values.tolist(), strict=True))


def _adam(params: Sequence[nn.Parameter], lr: float, weight_decay: float,
          device: torch.device) -> torch.optim.Adam:
    # The fused kernel does the whole step in one pass over all parameters (CPU since 2.4).
    try:
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - old builds / odd devices
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, foreach=True)


class DDPGAgent:
    """DDPG with replay, target networks and OU / Gaussian / parameter-space exploration.

    ``obs_dim``: length of observation vectors. ``action_low``/``action_high``: per-dim
    bounds; actions returned by ``act`` and stored by ``observe`` are clipped to them.
    ``output_activations``: per action dim ``tanh``, ``sigmoid`` (each mapped onto
    [low, high]) or ``clip``; TORCS uses ``("tanh", "sigmoid", "sigmoid")``; default all
    ``tanh``; with ``config.inverting_gradients`` all ``clip``.
    ``seed`` fixes network init, replay sampling and noise; on CPU the same seed and the same
    call sequence give bitwise the same actions and losses. ``update_impl``: ``fused`` (the
    default; hand-derived gradients over flat parameter buffers, see ``fast_update``; used for
    norm = layer / none: one native call per update where ``make native`` built the C++
    extension, else the Python version), ``native`` or ``python`` (that version of ``fused``,
    no fallback), or ``autograd`` (plain torch.autograd; always used for norm = batch and for
    TD3's options, see ``AgentConfig``). All compute the same update; ``update_backend``
    says which one runs.
    """

    def __init__(self, obs_dim: int, action_low: np.ndarray, action_high: np.ndarray,
                 config: AgentConfig | None = None, *,
                 output_activations: Sequence[str] | None = None, device: str = "cpu",
                 seed: int = 0, update_impl: str = "fused") -> None:
        self.config = cfg = config if config is not None else AgentConfig()
        self.obs_dim = int(obs_dim)
        if self.obs_dim <= 0:
            raise ValueError(f"obs_dim = {obs_dim}: must be > 0")
        self.action_low = np.asarray(action_low, dtype=np.float32).reshape(-1).copy()
        self.action_high = np.asarray(action_high, dtype=np.float32).reshape(-1).copy()
        if self.action_low.shape != self.action_high.shape:
            raise ValueError(f"action_low has {self.action_low.size} dims, action_high "
                             f"{self.action_high.size}")
        self.action_dim = int(self.action_low.size)
        kinds = list(output_activations) if output_activations is not None \
            else ["tanh"] * self.action_dim
        if len(kinds) != self.action_dim:
            raise ValueError(f"output_activations has {len(kinds)} entries; the action space "
                             f"has {self.action_dim} dims")
        if cfg.inverting_gradients:
            kinds = ["clip"] * self.action_dim
        self.output_activations = kinds
        self.device = resolve_device(device)
        self.seed = int(seed)
        if update_impl not in UPDATE_IMPLS:
            raise ValueError(f"update_impl = {update_impl!r}; allowed: {', '.join(UPDATE_IMPLS)}")
        # "native" / "python" pick the fused update's backend; both are "fused" in checkpoints
        backend = update_impl if update_impl in ("native", "python") else "auto"
        # TD3's options and a normalised critic exist in the autograd update only: they
        # override any requested one
        # (and so do clipped outputs beside squashed ones: the fused update does one kind)
        mixed = "clip" in kinds and any(k != "clip" for k in kinds)
        self.update_impl = "autograd" if cfg.norm == "batch" or update_impl == "autograd" \
            or cfg.td3 or cfg.critic_norm != "none" or mixed else "fused"
        # the TD target's discount of Q(s'): s' is n_step steps on
        self.bootstrap_gamma = float(cfg.gamma) ** int(cfg.n_step)
        # this episode's last n_step (obs, action, reward) not yet stored (n_step > 1)
        self._pending: deque[tuple[np.ndarray, np.ndarray, float]] = deque()
        # set by the trainer (RunConfig.mirror_replay): each row is stored with its mirror
        # image too; not part of a checkpoint (the run's config says it again)
        self.mirror: ReplayMirror | None = None

        self._np_rng = np.random.default_rng(self.seed)
        self._gen = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.actor = Actor(self.obs_dim, kinds, self.action_low.tolist(),
                               self.action_high.tolist(), cfg.actor_hidden, cfg.activation,
                               cfg.norm, cfg.final_init)
            self.critic = Critic(self.obs_dim, self.action_dim, cfg.critic_hidden,
                                 cfg.activation, cfg.final_init, cfg.critic_norm)
            # TD3's second critic, drawn after the first: the actor and critic 1 start as
            # in a DDPG agent of the same seed, and the twins start apart (their errors
            # must differ for the minimum of the two to help)
            self.critic2: Critic | None = None
            if cfg.twin_critics:
                self.critic2 = Critic(self.obs_dim, self.action_dim, cfg.critic_hidden,
                                      cfg.activation, cfg.final_init, cfg.critic_norm)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic2_target = copy.deepcopy(self.critic2)  # None without twin critics
        online: list[nn.Module] = [self.actor, self.critic]
        targets: list[nn.Module] = [self.actor_target, self.critic_target]
        if self.critic2 is not None and self.critic2_target is not None:
            online.append(self.critic2)
            targets.append(self.critic2_target)
        for net in online + targets:
            net.to(self.device)
        for net in targets:
            net.requires_grad_(False)
        # BatchNorm: acting uses running statistics (single samples), updates batch ones.
        self._batchnorm = cfg.norm == "batch"
        self.actor.eval()

        self._fused: FusedDDPGUpdate | None = None
        self.actor_opt: torch.optim.Adam | FlatAdam
        self.critic_opt: torch.optim.Adam | FlatAdam
        self.critic2_opt: torch.optim.Adam | None = None
        if self.update_impl == "fused":
            self._fused = FusedDDPGUpdate(
                self.actor, self.critic, self.actor_target, self.critic_target,
                gamma=self.bootstrap_gamma, tau=cfg.tau, actor_lr=cfg.actor_lr,
                critic_lr=cfg.critic_lr,
                weight_decay=cfg.weight_decay, activation=cfg.activation, backend=backend,
                preact_penalty=cfg.preact_penalty)
            self.actor_opt, self.critic_opt = self._fused.actor_opt, self._fused.critic_opt
        else:
            self.actor_opt = _adam(list(self.actor.parameters()), cfg.actor_lr, 0.0,
                                   self.device)
            self.critic_opt = _adam(list(self.critic.parameters()), cfg.critic_lr,
                                    cfg.weight_decay, self.device)
            if self.critic2 is not None:  # the same settings as critic 1, its own moments
                self.critic2_opt = _adam(list(self.critic2.parameters()), cfg.critic_lr,
                                         cfg.weight_decay, self.device)
        # the soft target update lerps these pairwise (one foreach call for all networks)
        self._online = [p for net in online for p in net.parameters()]
        self._target = [p for net in targets for p in net.parameters()]
        self._critic_params = list(self.critic.parameters())

        # Target policy smoothing draws from its own stream, so that turning it on leaves the
        # replay minibatches and the exploration noise of a seed as they were; it lives on
        # the agent's device, where the noise is added.
        self._target_noise_gen: torch.Generator | None = None
        if cfg.target_noise > 0:
            seq = np.random.SeedSequence([self.seed % 2**64, 0x7D3])
            self._target_noise_gen = torch.Generator(device=self.device).manual_seed(
                int(seq.generate_state(1, np.uint64)[0]))
        self._action_low_t = torch.from_numpy(self.action_low).to(self.device)
        self._action_high_t = torch.from_numpy(self.action_high).to(self.device)

        n = cfg.noise
        self.noise: OUNoise | GaussianNoise | None = None
        self.param_noise: ParamNoise | None = None
        self._perturbed: Actor | None = None
        self._scratch: Actor | None = None
        # a per-dim floor is checked against the action dims here, as theta/mu/sigma are
        self._noise_floors = n.floors(self.action_dim) if isinstance(n.floor, list) else None
        if n.kind == "ou":
            dim = self.action_dim
            self.noise = OUNoise(n.per_dim("theta", dim), n.per_dim("mu", dim),
                                 n.per_dim("sigma", dim), n.dt, self._np_rng)
        elif n.kind == "gaussian":
            self.noise = GaussianNoise(n.per_dim("sigma", self.action_dim), self._np_rng)
        else:
            self.param_noise = ParamNoise(n.param_initial_std, n.param_target_distance,
                                          n.param_adapt_every)
            self._perturbed = copy.deepcopy(self.actor).requires_grad_(False).eval()
            self._scratch = copy.deepcopy(self.actor).requires_grad_(False).eval()
            self.param_noise.perturb(self.actor, self._perturbed, self._gen)

        # exploring through the native backend: the flat parameters of each actor it may
        # explore with (the deterministic policy runs through torch, see act)
        self._act_flat: dict[int, torch.Tensor] = {}
        if self._fused is not None and self._fused.backend == "native":
            self._act_flat[id(self.actor)] = self._fused.actor_flat
            if self._perturbed is not None:
                self._act_flat[id(self._perturbed)] = flatten_parameters(self._perturbed)[0]

        # AgentConfig.actor_average_updates: the deterministic policy is this average of the
        # actor's weights (None: the actor itself); updates read and write the actor only
        self.actor_average: Actor | None = None
        self._average_pairs: tuple[list[torch.Tensor], list[torch.Tensor]] = ([], [])
        if cfg.actor_average_updates > 0:
            self.actor_average = copy.deepcopy(self.actor).requires_grad_(False).eval()
            # parameters and float buffers (batch norm's running statistics) alike
            self._average_pairs = (
                [t for t in self.actor_average.state_dict(keep_vars=True).values()
                 if t.is_floating_point()],
                [t for t in self.actor.state_dict(keep_vars=True).values()
                 if t.is_floating_point()])

        crash = cfg.crash_replay
        self.buffer = ReplayBuffer(
            cfg.buffer_size, self.obs_dim, self.action_dim, cfg.batch_size, self.device,
            crash_rows=crash.size if crash else 0,
            crash_draw=crash.rows(cfg.batch_size) if crash else 0)
        self._episode_rows = 0  # rows stored since the episode began (the crash memory's)
        # how the last ``follow`` training episodes ended (True: terminated), for a crash
        # memory whose share follows them
        self._recent_crashes: deque[bool] | None = (
            deque(maxlen=crash.follow) if crash is not None and crash.follow else None)
        self._in_flight = False  # an update(background=True) not yet settled
        self.last_losses: dict[str, float] | None = None  # what that update returned
        self.total_steps = 0
        self.updates = 0
        self.episodes = 0
        self.meta: dict[str, Any] = {}  # what ``save(meta=...)`` stored (see ``load``)

    @property
    def update_backend(self) -> str:
        """What runs ``update()``: ``native`` (the C++ extension), ``python`` (the fused update
        in torch ops), ``autograd``, or ``autograd (td3 options)`` / ``autograd (critic
        norm)`` (whatever was asked for: the fused updates are the paper's DDPG only)."""
        if self._fused is not None:
            return self._fused.backend
        if self.config.td3:
            return "autograd (td3 options)"
        return "autograd (critic norm)" if self.config.critic_norm != "none" else "autograd"

    # ------------------------------------------------------------------ acting

    def noise_scale(self) -> float | np.ndarray:
        """Current action-noise scale (linear decay over ``noise.decay_steps`` env steps):
        one number, or one per action dim where ``noise.floor`` is per dim."""
        n = self.config.noise
        if self._noise_floors is None:
            return n.scale(self.total_steps)
        return np.array([n.scale(self.total_steps, f) for f in self._noise_floors])

    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool = True) -> np.ndarray:
        """Action for one observation (float32, clipped to the bounds).

        ``explore=True`` adds action noise (OU/Gaussian, advancing the process) or uses the
        perturbed actor (parameter noise); ``explore=False`` is the deterministic policy.
        Waits for a background update first (:meth:`settle`).

        The deterministic policy always runs through the torch module, as an agent file's
        :class:`~torcs_lab.training.agent_file.Driver` does: the native backend's forward
        rounds differently, and a lap driven by either diverges from the other within
        seconds, so evaluations during training would not repeat on ``torcs-lab drive``.
        Exploring acts (every training step) take the native forward where there is one.
        """
        if self._in_flight:
            self.settle()
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)).reshape(1, self.obs_dim)
        net = self._perturbed if (explore and self._perturbed is not None) else \
            self.actor if explore else self.policy
        flat = self._act_flat.get(id(net)) if explore else None
        if flat is not None:  # the native backend: one call instead of ~10 torch ops
            a = self._fused.actor_forward_native(flat, x)[0].numpy()  # type: ignore[union-attr]
        else:
            a = net(x.to(self.device))[0].cpu().numpy()
        if explore and self.noise is not None:
            a = a + self.noise_scale() * self.noise.sample()
        return np.clip(a, self.action_low, self.action_high).astype(np.float32, copy=False)

    @property
    def policy(self) -> Actor:
        """The deterministic policy: what ``act(explore=False)`` runs, evaluations drive and
        agent files hold; the actor, or its weight average (``actor_average_updates``)."""
        return self.actor_average if self.actor_average is not None else self.actor

    @staticmethod
    def policy_state(st: dict[str, Any]) -> dict[str, torch.Tensor]:
        """The weights of ``policy`` in a ``state_dict`` output (a checkpoint): the actor's
        weight average where the agent kept one, else the actor."""
        return st.get("actor_average") or st["actor"]

    def set_lr_scale(self, scale: float) -> None:
        """Run the following updates at ``scale`` times the configured learning rates
        (``actor_lr``, ``critic_lr``; TD3's second critic too), on every update
        implementation. The trainer's schedule (``AgentConfig.lr_decay_to``) calls it; the
        scale is not saved, the caller sets it again after a load."""
        if not scale > 0:
            raise ValueError(f"learning-rate scale {scale!r} must be > 0")
        self.settle()
        cfg = self.config
        actor_lr, critic_lr = cfg.actor_lr * scale, cfg.critic_lr * scale
        if self._fused is not None:
            self._fused.set_learning_rates(actor_lr, critic_lr)
            return
        for opt, lr in ((self.actor_opt, actor_lr), (self.critic_opt, critic_lr),
                        (self.critic2_opt, critic_lr)):
            for group in opt.param_groups if opt is not None else ():
                group["lr"] = lr

    def episode_start(self) -> None:
        """Call at the start of every episode: resets OU state, resamples parameter noise
        (and forgets an n-step tail of an episode that ended without ``observe`` saying so,
        e.g. lost to a simulator error)."""
        self.settle()
        self._pending.clear()
        self._episode_rows = 0
        if self.noise is not None:
            self.noise.reset()
        if self.param_noise is not None:
            assert self._perturbed is not None
            self.param_noise.perturb(self.actor, self._perturbed, self._gen)
        self.episodes += 1

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, truncated: bool) -> None:
        """Store one transition (the action is clipped to the bounds) and count the step.

        With ``n_step`` = n > 1 the row of step t is stored at step t + n - 1 (or at the
        episode's end), with the discounted sum of its n rewards and the state n steps on
        (see ``AgentConfig.n_step`` for the episode's last rows)."""
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(-1), self.action_low,
                    self.action_high)
        self.total_steps += 1
        n = self.config.n_step
        if n == 1:
            self._store(obs, a, float(reward), next_obs, bool(terminated), bool(truncated))
        else:
            pending = self._pending
            pending.append((np.array(obs, dtype=np.float32), a, float(reward)))
            if terminated:  # nothing to bootstrap from: every pending row ends here
                while pending:
                    self._store_pending(next_obs, terminated=True, truncated=False)
            elif len(pending) == n:
                self._store_pending(next_obs, terminated=False, truncated=bool(truncated))
            if truncated:
                pending.clear()  # rows with fewer than n rewards would need gamma ** k
        crash = self.config.crash_replay
        if terminated and crash is not None:
            per_step = 1 if self.mirror is None else 2
            self.buffer.remember_last(min(self._episode_rows, crash.window * per_step))
        if terminated or truncated:
            self._episode_rows = 0
            if self._recent_crashes is not None:
                self._recent_crashes.append(bool(terminated))
                self._follow_crashes()

    def _follow_crashes(self) -> None:
        """Set the crash memory's draw from the recent episodes' crash rate (``follow``)."""
        crash, recent = self.config.crash_replay, self._recent_crashes
        assert crash is not None and recent is not None
        rate = sum(recent) / len(recent) if recent else 1.0
        self.buffer.set_crash_draw(crash.rows_following(self.config.batch_size, rate))

    def _store_pending(self, next_obs: np.ndarray, *, terminated: bool,
                       truncated: bool) -> None:
        """Store the oldest pending row with the discounted sum of the rewards after it."""
        gamma = self.config.gamma
        ret = 0.0
        for _o, _a, r in reversed(self._pending):
            ret = r + gamma * ret
        o, a, _r = self._pending.popleft()
        self._store(o, a, ret, next_obs, terminated, truncated)

    def _store(self, obs: np.ndarray, action: np.ndarray, ret: float, next_obs: np.ndarray,
               terminated: bool, truncated: bool) -> None:
        """One replay row, and with ``mirror`` its mirror image right after it (the reward
        of Ganesh et al. and the road are the same mirror-wise: the row is a transition of
        the mirrored track)."""
        self.buffer.add(obs, action, ret, next_obs, terminated, truncated)
        self._episode_rows += 1 if self.mirror is None else 2
        if self.mirror is not None:
            m = self.mirror
            self.buffer.add(m.obs(obs), m.action(action), ret, m.obs(next_obs), terminated,
                            truncated)

    # ------------------------------------------------------------------ learning

    @property
    def can_update_in_background(self) -> bool:
        """Whether ``update(background=True)`` runs on another thread here: the native
        backend without parameter noise (whose adaptation needs the update's result at
        once); otherwise it is the ordinary update."""
        return (self._fused is not None and self._fused.backend == "native"
                and self.param_noise is None)

    def settle(self) -> None:
        """Wait for the update ``update(background=True)`` started, if one runs; its losses
        are then ``last_losses``. Every method that reads or writes the networks calls it;
        call it yourself before touching ``actor``, ``critic`` or their optimisers."""
        if self._in_flight:
            assert self._fused is not None
            self._in_flight = False
            self.last_losses = _fused_losses(self._fused.wait())
            self._average_step()

    def _average_step(self) -> None:
        """Move the weight average 1/N of the way to the actor (after each update)."""
        if self.actor_average is not None:
            with torch.no_grad():
                torch._foreach_lerp_(self._average_pairs[0], self._average_pairs[1],
                                     1.0 / self.config.actor_average_updates)

    def update(self, background: bool = False) -> dict[str, float] | None:
        """One gradient update of critic, actor and targets.

        Returns ``{"critic_loss", "actor_loss", "q_mean"}`` (plus ``param_noise_std`` and
        ``param_noise_distance`` when parameter noise adapted), or ``None`` while
        ``total_steps < warmup_steps`` or the buffer holds fewer than ``batch_size`` rows.
        With ``twin_critics`` also ``critic2_loss``; with ``policy_delay > 1`` the actor and
        targets move on every ``policy_delay``-th update only, and ``actor_loss`` is there
        only on those.

        ``background=True`` (where ``can_update_in_background``): the minibatch is drawn
        now, the update runs on the native backend's thread and this returns ``{}`` at once
        (its losses are ``last_losses`` after :meth:`settle`); ``observe`` may run
        meanwhile, and the next ``act`` (or anything that reads the networks) waits for it.
        The same minibatch, the same arithmetic: the result is bitwise the ordinary
        update's.
        """
        cfg = self.config
        self.settle()
        if self.total_steps < cfg.warmup_steps or len(self.buffer) < cfg.batch_size:
            return None
        if background and self.can_update_in_background:
            assert self._fused is not None
            self._in_flight = self._fused.begin_step_replay(self.buffer, self._gen)
            self.updates += 1
            return {}
        if self._fused is not None:
            out = _fused_losses(self._fused.step_replay(self.buffer, self._gen))
        else:
            b = self.buffer.sample(self._gen)
            out = self._autograd_step(b.obs, b.action, b.reward, b.next_obs, b.terminated)
        self.updates += 1
        self._average_step()
        if self.param_noise is not None and self.updates % self.param_noise.adapt_every == 0:
            assert self._scratch is not None
            obs = self.buffer.sample_obs(cfg.batch_size, self._gen)
            out["param_noise_distance"] = self.param_noise.adapt(self.actor, self._scratch, obs,
                                                                 self._gen)
            out["param_noise_std"] = self.param_noise.std
        return out

    def _autograd_step(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
                       next_obs: torch.Tensor, terminated: torch.Tensor) -> dict[str, float]:
        """The update written with torch.autograd: the reference of the fused ones, the one
        for BatchNorm, and the one with TD3's options. Returns ``update()``'s losses."""
        cfg = self.config
        # policy_delay: this update (number self.updates + 1) steps the actor and targets too
        actor_step = (self.updates + 1) % cfg.policy_delay == 0
        if self._batchnorm:
            self.actor.train()
            self.actor_target.train()
        y = self._td_target(reward, next_obs, terminated)
        q = self.critic(obs, action)
        loss_q = torch.mean((q - y) ** 2)
        self.critic_opt.zero_grad(set_to_none=True)
        loss_q.backward()
        self.critic_opt.step()
        losses = {"critic_loss": loss_q.detach()}
        if self.critic2 is not None:  # regressed on the same target y
            assert self.critic2_opt is not None
            loss_q2 = torch.mean((self.critic2(obs, action) - y) ** 2)
            self.critic2_opt.zero_grad(set_to_none=True)
            loss_q2.backward()
            self.critic2_opt.step()
            losses["critic2_loss"] = loss_q2.detach()

        if actor_step:
            # the actor ascends critic 1 only (TD3 too: the minimum is for the target)
            for p in self._critic_params:
                p.requires_grad_(False)
            u = self.actor.pre_activation(obs)
            loss_mu = -self.critic(obs, self.actor.bound(u)).mean()
            if cfg.preact_penalty > 0:
                loss_mu = loss_mu + cfg.preact_penalty * (u * u).sum(dim=1).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            loss_mu.backward()
            self.actor_opt.step()
            for p in self._critic_params:
                p.requires_grad_(True)
            losses["actor_loss"] = loss_mu.detach()

            with torch.no_grad():
                torch._foreach_lerp_(self._target, self._online, cfg.tau)
            if self._batchnorm:
                self._sync_bn_stats()
        if self._batchnorm:
            self.actor.eval()
        losses["q_mean"] = q.detach().mean()
        # one device-to-host copy for all of them
        return dict(zip(losses, torch.stack(list(losses.values())).tolist(), strict=True))

    @torch.no_grad()
    def _td_target(self, reward: torch.Tensor, next_obs: torch.Tensor,
                   terminated: torch.Tensor) -> torch.Tensor:
        """y = r + gamma * (1 - terminated) * Q'(s', a'), a' = mu'(s') (DDPG), with TD3's
        options: a' smoothed by clipped noise, Q' the smaller of the two target critics.
        Draws the target noise (advances its generator)."""
        cfg = self.config
        next_action = self.actor_target(next_obs)
        if self._target_noise_gen is not None:
            # target policy smoothing: bootstrap from a small neighbourhood of mu'(s'), not
            # from a narrow peak of the critic; the noise is in action units
            eps = torch.randn(next_action.shape, generator=self._target_noise_gen,
                              device=self.device) * cfg.target_noise
            eps = eps.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            next_action = torch.clamp(next_action + eps, self._action_low_t, self._action_high_t)
        q_next = self.critic_target(next_obs, next_action)
        if self.critic2_target is not None:
            # clipped double Q: the smaller estimate, against the overestimation that the
            # actor's maximisation feeds back into a single critic's own target
            q_next = torch.min(q_next, self.critic2_target(next_obs, next_action))
        return torch.addcmul(reward, 1.0 - terminated, q_next, value=self.bootstrap_gamma)

    @torch.no_grad()
    def _sync_bn_stats(self) -> None:
        # Target BatchNorm layers use batch statistics in the TD target; their running
        # statistics only matter if someone evaluates the target, so they track the actor's.
        for bt, bo in zip(self.actor_target.buffers(), self.actor.buffers(), strict=True):
            if bt.dtype.is_floating_point:
                bt.lerp_(bo, self.config.tau)
            else:
                bt.copy_(bo)

    # ------------------------------------------------------------------ persistence

    def state_dict(self, include_replay: bool = False) -> dict[str, Any]:
        """Everything needed to continue exactly (see ``save``)."""
        self.settle()
        np_state = np.random.get_state()
        py_state = random.getstate()
        return {
            "format": CHECKPOINT_FORMAT,
            "obs_dim": self.obs_dim,
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "output_activations": list(self.output_activations),
            "config": self.config.model_dump(mode="json"),
            "seed": self.seed,
            "update_impl": self.update_impl,
            "actor": self.actor.state_dict(),
            "actor_average": self.actor_average.state_dict()
            if self.actor_average is not None else None,
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            # TD3's (None without them; checkpoints from before they existed lack the keys)
            "critic2": self.critic2.state_dict() if self.critic2 is not None else None,
            "critic2_target": self.critic2_target.state_dict()
            if self.critic2_target is not None else None,
            "critic2_opt": self.critic2_opt.state_dict() if self.critic2_opt is not None
            else None,
            "target_noise_rng": self._target_noise_gen.get_state()
            if self._target_noise_gen is not None else None,
            "noise": self.noise.state_dict() if self.noise is not None else None,
            "param_noise": self.param_noise.state_dict() if self.param_noise is not None
            else None,
            "perturbed_actor": self._perturbed.state_dict() if self._perturbed is not None
            else None,
            "agent_np_rng": self._np_rng.bit_generator.state,
            "agent_torch_rng": self._gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)),
                          *np_state[2:]],
            "python_rng": [py_state[0], list(py_state[1]), py_state[2]],
            "total_steps": self.total_steps,
            "updates": self.updates,
            "episodes": self.episodes,
            "recent_crashes": list(self._recent_crashes)
            if self._recent_crashes is not None else None,
            "replay": self.buffer.state_dict() if include_replay else None,
        }

    def save(self, path: str | os.PathLike[str], include_replay: bool = False,
             meta: dict[str, Any] | None = None) -> None:
        """Write a checkpoint: networks, targets, optimisers (with ``twin_critics`` the
        second critic's too), noise state, RNG states (agent's own, the target-noise one,
        and the global torch/numpy/python ones), step counters, and with
        ``include_replay`` the replay buffer. ``meta`` (plain JSON-like values) is stored
        with it and comes back as ``agent.meta`` (the trainer records the run's id and
        config hash there). Written atomically: a temporary file, fsync, rename."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        st = self.state_dict(include_replay)
        st["meta"] = dict(meta or {})
        # which backend computed the updates (native and python round differently): a
        # trainer resuming a run asks ``load`` for the same one, to continue bit for bit
        st["update_backend"] = self.update_backend
        with open(tmp, "wb") as f:
            torch.save(st, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str = "cpu", *,
             update_impl: str | None = None) -> DDPGAgent:
        """Restore an agent saved with ``save``; it continues exactly where it stopped
        (bitwise on CPU when the replay buffer was included). Also restores the global
        torch/numpy/python RNG states saved with it. Read with ``weights_only=True``
        (tensors and plain containers only: loading runs no code from the file). A file
        that is damaged or no agent file raises ``AgentFileError`` (one line).

        ``update_impl``: the update to continue with (e.g. the ``native`` or ``python``
        backend the file was trained with, ``agent.meta["saved_update_backend"]``); where it
        cannot be had here, the file's own setting (the default) is used instead."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint {path} does not exist")
        try:
            st = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unreadable file: say so in one line
            raise AgentFileError(f"checkpoint {path} cannot be read: {load_failure(path, e)}"
                                 ) from None
        if not isinstance(st, dict) or st.get("format") != CHECKPOINT_FORMAT:
            what = st.get("format") if isinstance(st, dict) else type(st).__name__
            raise AgentFileError(f"checkpoint {path}: format {what!r}, this version reads "
                                 f"{CHECKPOINT_FORMAT}")
        impl = st.get("update_impl", "fused")
        try:
            def make(impl: str) -> DDPGAgent:
                return cls(st["obs_dim"], np.asarray(st["action_low"], dtype=np.float32),
                           np.asarray(st["action_high"], dtype=np.float32),
                           AgentConfig.model_validate(st["config"]),
                           output_activations=st["output_activations"], device=device,
                           seed=st["seed"], update_impl=impl)

            agent = None
            if update_impl is not None and update_impl != impl:
                with contextlib.suppress(RuntimeError, ValueError):  # not to be had here
                    agent = make(update_impl)
            if agent is None:
                agent = make(impl)
            agent.load_state_dict(st)
        except (KeyError, TypeError, ValueError, RuntimeError, AssertionError) as e:
            raise AgentFileError(f"checkpoint {path} is incomplete or does not fit this "
                                 f"agent ({type(e).__name__}: {str(e)[:200]})") from None
        agent.meta = dict(st.get("meta") or {})
        agent.meta["saved_update_backend"] = str(st.get("update_backend") or "")
        return agent

    # ------------------------------------------------------------------ in-memory rollback

    def snapshot(self, rows_ahead: int) -> dict[str, Any]:
        """Everything ``rollback`` needs to undo the next ``rows_ahead`` env steps: the
        agent's state (networks, optimisers, noise, RNGs, counters) and the replay rows
        those steps may overwrite. The trainer takes one at every episode start, so that
        a run stopped mid-episode checkpoints exactly the state at that episode's start."""
        buf = self.buffer
        n = min(int(rows_ahead), buf.capacity)
        idx = (buf.pos + np.arange(n)) % buf.capacity
        if buf.crash_capacity:  # a crash in those steps writes its window there
            m = min(int(rows_ahead), buf.crash_capacity)
            idx = np.concatenate([idx, buf.capacity + (buf.crash_pos + np.arange(m))
                                  % buf.crash_capacity])
        return {
            "state": copy.deepcopy(self.state_dict(include_replay=False)),
            "replay_pos": buf.pos,
            "replay_size": buf.size,
            "crash_pos": buf.crash_pos,
            "crash_size": buf.crash_size,
            "replay_idx": idx,
            "replay_rows": {k: v[idx].copy() for k, v in buf._np.items()},
        }

    def rollback(self, snap: dict[str, Any]) -> None:
        """Return to the state of ``snapshot``: what was learnt, sampled and stored since
        is undone (only valid for at most the ``rows_ahead`` steps it was taken for)."""
        self.settle()
        self.load_state_dict(snap["state"])
        self._pending.clear()  # snapshots are taken at episode starts, where none is pending
        buf = self.buffer
        for k, rows in snap["replay_rows"].items():
            buf._np[k][snap["replay_idx"]] = rows
        buf.pos = int(snap["replay_pos"])
        buf.size = int(snap["replay_size"])
        buf.crash_pos = int(snap["crash_pos"])
        buf.crash_size = int(snap["crash_size"])
        self._episode_rows = 0

    def load_state_dict(self, st: dict[str, Any]) -> None:
        """Restore from ``state_dict`` output (networks must have the same shapes)."""
        self.settle()
        self.actor.load_state_dict(st["actor"])
        if self.actor_average is not None:
            # a state from an agent without the option: the average starts at its actor, as
            # a new agent's starts at its initial actor
            self.actor_average.load_state_dict(self.policy_state(st))
        self.critic.load_state_dict(st["critic"])
        self.actor_target.load_state_dict(st["actor_target"])
        self.critic_target.load_state_dict(st["critic_target"])
        self.actor_opt.load_state_dict(st["actor_opt"])
        self.critic_opt.load_state_dict(st["critic_opt"])
        if self.critic2 is not None:  # a file without them does not fit: KeyError/TypeError
            assert self.critic2_target is not None and self.critic2_opt is not None
            self.critic2.load_state_dict(st["critic2"])
            self.critic2_target.load_state_dict(st["critic2_target"])
            self.critic2_opt.load_state_dict(st["critic2_opt"])
        if self._target_noise_gen is not None:
            self._target_noise_gen.set_state(st["target_noise_rng"])
        if self.noise is not None and st["noise"] is not None:
            self.noise.load_state_dict(st["noise"])
        if self.param_noise is not None and st["param_noise"] is not None:
            self.param_noise.load_state_dict(st["param_noise"])
            assert self._perturbed is not None
            self._perturbed.load_state_dict(st["perturbed_actor"])
        self._np_rng.bit_generator.state = st["agent_np_rng"]
        self._gen.set_state(st["agent_torch_rng"])
        torch.set_rng_state(st["torch_rng"])
        ns = st["numpy_rng"]
        np.random.set_state((ns[0], ns[1].numpy().astype(np.uint32), *ns[2:]))
        ps = st["python_rng"]
        random.setstate((ps[0], tuple(ps[1]), ps[2]))
        self.total_steps = int(st["total_steps"])
        self.updates = int(st["updates"])
        self.episodes = int(st["episodes"])
        if st.get("replay") is not None:
            self.buffer.load_state_dict(st["replay"])
        if self._recent_crashes is not None:
            self._recent_crashes.clear()
            self._recent_crashes.extend(bool(c) for c in st.get("recent_crashes") or ())
            self._follow_crashes()
        self.actor.eval()

    def __repr__(self) -> str:
        return (f"DDPGAgent(obs_dim={self.obs_dim}, action_dim={self.action_dim}, "
                f"device={self.device}, total_steps={self.total_steps}, updates={self.updates})")
