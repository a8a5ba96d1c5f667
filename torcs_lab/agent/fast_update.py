"""The DDPG update with hand-derived gradients (the default for ``norm`` = layer / none).

Same maths as the autograd version in ``ddpg.py`` (a test checks they agree), but:

* no autograd graph: forward passes keep the few activations the backward needs, backward
  passes are explicit matmuls written straight into one flat gradient buffer per network;
* the actor step takes only dQ/da = g_z2 @ W2[:, actions] from the critic (the action joins
  at the critic's second layer), so the critic's first layer is never back-propagated and no
  critic weight gradient is formed there;
* each network's parameters are views into one flat tensor, so Adam is one call of PyTorch's
  fused Adam kernel per network (one pass over memory) and the soft target update one
  ``lerp_`` per network.

``backend``: ``native`` runs the whole update as one call of the C++ extension
(``torcs_lab.agent.native``, built by ``make native``; ``native/ddpg_update.cpp``): the same
products (``update_products``) through MKL's sgemm into preallocated buffers, plain loops for
everything else, each weight gradient formed in cache-sized blocks of rows with the Adam +
soft target step of each block right after it (so those gradients never reach the flat
gradient buffer, unless ``keep_grads``). ``python`` is the update below (about 70 torch ops
per update; on CUDA and wherever the extension is not built). ``auto`` (default) is
``native`` when it can be, else ``python``. Both use the same flat buffers and optimiser
state, so checkpoints move between them (the two round differently: a run continues bit
for bit only on the backend it was trained with).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from torcs_lab.agent import native
from torcs_lab.agent.networks import Actor, Critic, inverted_gradient
from torcs_lab.agent.replay import ReplayBuffer

_SELU_ALPHA = 1.6732632423543772
_SELU_SCALE = 1.0507009873554805
_aten = torch.ops.aten


"""The native update forms each weight gradient in blocks of whole rows of W of at most this
many floats (64 KiB), each followed at once by its Adam + target step (``kBlockFloats``)."""


Alloc = Callable[[int], torch.Tensor]  # n -> n float32 zeros
HUGE_PAGE_MIN = 1 << 16  # floats: flat buffers this large go into huge-page blocks


def flatten_parameters(module: nn.Module, alloc: Alloc | None = None
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-home ``module``'s parameters as views of one flat tensor; returns (flat, flat_grad).

    ``state_dict``/``load_state_dict`` keep working (they copy into the views). ``alloc``
    (CPU only) makes the two flat tensors, e.g. the native module's ``huge_zeros``.
    """
    params = list(module.parameters())
    n = sum(p.numel() for p in params)
    dev = params[0].device
    if alloc is not None and dev.type == "cpu":
        flat, grad = alloc(n), alloc(n)
    else:
        flat = torch.empty(n, dtype=torch.float32, device=dev)
        grad = torch.zeros(n, dtype=torch.float32, device=dev)
    off = 0
    for p in params:
        k = p.numel()
        flat[off:off + k].copy_(p.detach().reshape(-1))
        p.data = flat[off:off + k].view_as(p)
        off += k
    return flat, grad


def _grad_views(module: nn.Module, grad: torch.Tensor) -> dict[int, torch.Tensor]:
    out, off = {}, 0
    for p in module.parameters():
        k = p.numel()
        out[id(p)] = grad[off:off + k].view_as(p)
        off += k
    return out


def _act_(name: str, x: torch.Tensor) -> torch.Tensor:
    """In place: the backward passes only need the activation's output."""
    if name == "relu":
        return x.relu_()
    if name == "tanh":
        return x.tanh_()
    if name == "elu":
        return F.elu_(x)
    return F.selu(x, inplace=True)


def _act_backward(name: str, grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """d act / d input given the activation's output (all four are invertible in that sense)."""
    if name == "relu":
        return _aten.threshold_backward(grad, out, 0)
    if name == "tanh":
        return _aten.tanh_backward(grad, out)
    if name == "elu":
        return _aten.elu_backward(grad, 1.0, 1, 1, True, out)
    return _aten.elu_backward(grad, _SELU_ALPHA, _SELU_SCALE, 1, True, out)


@dataclass
class _Layer:
    lin: nn.Linear
    norm: nn.LayerNorm | None
    act: str


class FlatAdam:
    """Adam over one flat parameter tensor (PyTorch's own fused Adam kernel: one pass over
    memory; L2 ``weight_decay`` added to the gradient as ``torch.optim.Adam`` does), followed
    by the soft update of its target copy: ``target <- target + tau (param - target)``."""

    def __init__(self, param: torch.Tensor, grad: torch.Tensor, target: torch.Tensor,
                 lr: float, tau: float, weight_decay: float = 0.0,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8,
                 alloc: Alloc | None = None) -> None:
        self.param, self.grad, self.target = param, grad, target
        self.lr, self.tau, self.weight_decay = float(lr), float(tau), float(weight_decay)
        self.betas, self.eps = betas, float(eps)
        cpu = alloc is not None and param.device.type == "cpu"
        self.m = alloc(param.numel()) if cpu else torch.zeros_like(param)  # type: ignore[misc]
        self.v = alloc(param.numel()) if cpu else torch.zeros_like(param)  # type: ignore[misc]
        self.steps = 0
        self._step_t = torch.zeros((), dtype=torch.float32, device=param.device)
        self._fused = True

    @property
    def uses_fused_kernel(self) -> bool:
        """False once the fused kernel failed on this build and the six-op formula took over."""
        return self._fused

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step on ``param`` from ``grad``, then the target update."""
        self.steps += 1
        self._step_t.fill_(self.steps)
        b1, b2 = self.betas
        if self._fused:
            try:
                torch._fused_adam_([self.param], [self.grad], [self.m], [self.v], [],
                                   [self._step_t], amsgrad=False, lr=self.lr, beta1=b1,
                                   beta2=b2, weight_decay=self.weight_decay, eps=self.eps,
                                   maximize=False, grad_scale=None, found_inf=None)
                self.target.lerp_(self.param, self.tau)
                return
            except (RuntimeError, TypeError, AttributeError):  # pragma: no cover
                self._fused = False  # a build without the kernel: same formula, six ops
        g = self.grad
        if self.weight_decay:
            g = g.add(self.param, alpha=self.weight_decay)
        self.m.lerp_(g, 1 - b1)
        self.v.mul_(b2).addcmul_(g, g, value=1 - b2)
        bc1 = 1 - b1 ** self.steps
        c = math.sqrt(1 - b2 ** self.steps)
        denom = (self.v.sqrt() / c).add_(self.eps)
        self.param.addcdiv_(self.m, denom, value=-self.lr / bc1)
        self.target.lerp_(self.param, self.tau)

    def state_dict(self) -> dict[str, object]:
        return {"kind": "flat_adam", "m": self.m.clone(), "v": self.v.clone(),
                "steps": self.steps, "lr": self.lr, "weight_decay": self.weight_decay}

    def load_state_dict(self, st: dict[str, object]) -> None:
        if st.get("kind") != "flat_adam":
            raise ValueError("optimizer state in the checkpoint is not from the fused update "
                             "(was it saved with update_impl = 'autograd' or norm = 'batch'?)")
        m, v = st["m"], st["v"]
        assert isinstance(m, torch.Tensor) and isinstance(v, torch.Tensor)
        self.m.copy_(m)
        self.v.copy_(v)
        self.steps = int(st["steps"])  # type: ignore[arg-type]


class FusedDDPGUpdate:
    """Owns the flat parameter/gradient buffers and performs one DDPG update."""

    def __init__(self, actor: Actor, critic: Critic, actor_target: Actor,
                 critic_target: Critic, *, gamma: float, tau: float, actor_lr: float,
                 critic_lr: float, weight_decay: float, activation: str,
                 backend: str = "auto", preact_penalty: float = 0.0) -> None:
        if any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in actor.modules()):
            raise ValueError("the fused update handles norm = 'layer' or 'none', not 'batch'")
        if backend not in ("auto", "native", "python"):
            raise ValueError(f"backend = {backend!r}; allowed: auto, native, python")
        self.gamma, self.tau, self.act = float(gamma), float(tau), activation
        self.preact_penalty = float(preact_penalty)  # AgentConfig.preact_penalty
        self.actor, self.critic = actor, critic
        self.actor_target, self.critic_target = actor_target, critic_target
        # the native backend keeps the flat state in 2 MiB-aligned blocks advised for
        # transparent huge pages (fewer TLB misses over ~7 MB per update)
        mod = native.load() if backend != "python" else None
        alloc = None
        if mod is not None:
            def alloc(n: int) -> torch.Tensor:  # small networks: not worth a 2 MiB block
                return mod.huge_zeros(n) if n >= HUGE_PAGE_MIN else torch.zeros(n)
        self.actor_flat, self.actor_grad = flatten_parameters(actor, alloc)
        self.critic_flat, self.critic_grad = flatten_parameters(critic, alloc)
        self.actor_t_flat, _ = flatten_parameters(actor_target, alloc)
        self.critic_t_flat, _ = flatten_parameters(critic_target, alloc)
        self.actor_opt = FlatAdam(self.actor_flat, self.actor_grad, self.actor_t_flat, actor_lr,
                                  tau, alloc=alloc)
        self.critic_opt = FlatAdam(self.critic_flat, self.critic_grad, self.critic_t_flat,
                                   critic_lr, tau, weight_decay, alloc=alloc)
        self._ag = _grad_views(actor, self.actor_grad)
        self._cg = _grad_views(critic, self.critic_grad)
        self.h1 = critic.l1.out_features
        self._out_gain = (actor.out_scale * actor.out_k).detach()
        # AgentConfig.inverting_gradients: every output clipped (one kind for all: the agent
        # sends actors with both kinds to the autograd update)
        if actor.clip_any and not actor.clip_all:
            raise ValueError("the fused update bounds every output the same way: all clip or "
                             "none")
        self.clip = actor.clip_all
        self._layers = {id(m): self._actor_layers(m, activation) for m in (actor, actor_target)}
        self._rest = {id(m): self._critic_rest(m) for m in (critic, critic_target)}
        self._native = self._make_native(backend)
        self.backend = "native" if self._native is not None else "python"
        if self._native is not None and self.preact_penalty > 0:
            self._native.set_preact_penalty(self.preact_penalty)  # type: ignore[attr-defined]
        if self._native is not None and self.clip:
            self._native.set_output_clip(True)  # type: ignore[attr-defined]

    def _make_native(self, backend: str) -> object | None:
        """The C++ update over the same buffers, or None (``python``; CUDA; not built)."""
        if backend == "python":
            return None
        why = None
        if self.actor_flat.device.type != "cpu":
            why = f"the native update runs on CPU, the agent is on {self.actor_flat.device}"
        mod = native.load() if why is None else None
        if mod is None:
            if backend == "native":
                raise RuntimeError(f"backend = 'native': {why or native.status()[1]}")
            return None
        layers = self._layers[id(self.actor)]
        norms = [la.norm for la in layers if la.norm is not None]
        eps = {float(n.eps) for n in norms}
        if len(eps) > 1 or any(not n.elementwise_affine for n in norms):
            if backend == "native":
                raise RuntimeError("backend = 'native' needs affine layer norms with one eps")
            return None
        a, c = self.actor, self.critic
        hidden = [c.l1.out_features, c.l2.out_features,
                  *(lin.out_features for lin in self._rest[id(c)])]
        ao, co = self.actor_opt, self.critic_opt
        return mod.Update(
            layers[0].lin.in_features, a.out.out_features,
            [la.lin.out_features for la in layers], hidden,
            native.ACTIVATION_CODES[self.act], bool(norms), eps.pop() if eps else 1e-5,
            [self.actor_flat, self.actor_grad, ao.m, ao.v, self.actor_t_flat],
            [self.critic_flat, self.critic_grad, co.m, co.v, self.critic_t_flat],
            a.out_k.detach().contiguous(), a.out_scale.detach().contiguous(),
            a.out_offset.detach().contiguous(), self.gamma, self.tau, ao.lr, co.lr,
            co.weight_decay, ao.betas[0], ao.betas[1], ao.eps)

    # ---------------------------------------------------------------- structure

    @staticmethod
    def _actor_layers(actor: Actor, act: str) -> list[_Layer]:
        layers, mods = [], list(actor.body)
        i = 0
        while i < len(mods):
            lin = mods[i]
            assert isinstance(lin, nn.Linear)
            norm = mods[i + 1] if isinstance(mods[i + 1], nn.LayerNorm) else None
            i += 3 if norm is not None else 2
            layers.append(_Layer(lin, norm, act))
        return layers

    @staticmethod
    def _critic_rest(critic: Critic) -> list[nn.Linear]:
        return [m for m in critic.rest if isinstance(m, nn.Linear)]

    # ---------------------------------------------------------------- forward passes

    def actor_forward(self, actor: Actor, s: torch.Tensor, keep: bool
                      ) -> tuple[torch.Tensor, list[tuple], torch.Tensor]:
        """mu(s); with ``keep`` also what the backward needs: per layer (input, z, ln stats,
        output), then (last hidden output, u = k*o), and tanh(u) (clip: clamp(u, -1, 1))."""
        saved: list[tuple] = []
        h = s
        for layer in self._layers[id(actor)]:
            z = torch.addmm(layer.lin.bias, h, layer.lin.weight.t())
            if layer.norm is not None:
                n, mean, rstd = _aten.native_layer_norm(z, [z.shape[1]], layer.norm.weight,
                                                        layer.norm.bias, layer.norm.eps)
            else:
                n, mean, rstd = z, None, None
            out = _act_(self.act, n)
            if keep:
                saved.append((h, z, mean, rstd, out))
            h = out
        o = torch.addmm(actor.out.bias, h, actor.out.weight.t())
        u = o * actor.out_k
        t = u.clamp(-1.0, 1.0) if self.clip else torch.tanh(u)
        a = torch.addcmul(actor.out_offset, t, actor.out_scale)
        if keep:
            saved.append((h, u))
        return a, saved, t

    def critic_forward(self, critic: Critic, s: torch.Tensor, a: torch.Tensor
                       ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Q(s, a) and the layer inputs/outputs: [s, h1, cat(h1, a), h2, ..., h_last]."""
        h1 = _act_(self.act, torch.addmm(critic.l1.bias, s, critic.l1.weight.t()))
        c = torch.cat((h1, a), dim=1)
        h = _act_(self.act, torch.addmm(critic.l2.bias, c, critic.l2.weight.t()))
        hs = [s, h1, c, h]
        for lin in self._rest[id(critic)]:
            h = _act_(self.act, torch.addmm(lin.bias, h, lin.weight.t()))
            hs.append(h)
        q = torch.addmm(critic.out.bias, h, critic.out.weight.t())
        return q, hs

    # ---------------------------------------------------------------- backward passes

    def _critic_backward_to_z2(self, g_q: torch.Tensor, hs: list[torch.Tensor],
                               grads: dict[int, torch.Tensor] | None) -> torch.Tensor:
        """From dL/dq down to dL/dz2 (pre-activation of the second layer); writes weight
        gradients on the way when ``grads`` is given."""
        critic = self.critic
        lins = [critic.l2, *self._rest[id(critic)]]
        g = g_q
        w_next = critic.out
        for idx in range(len(lins) - 1, -1, -1):
            h_out = hs[3 + idx]
            if grads is not None:
                torch.mm(g.t(), h_out, out=grads[id(w_next.weight)])
                torch.sum(g, 0, out=grads[id(w_next.bias)])
            g = _act_backward(self.act, torch.mm(g, w_next.weight), h_out)
            w_next = lins[idx]
        return g  # dL/dz2

    def _actor_backward(self, g_a: torch.Tensor, saved: list[tuple], t: torch.Tensor) -> None:
        actor, grads = self.actor, self._ag
        h_last, u = saved[-1]
        if self.clip:  # through clamp(k o) * scale, gradients inverted at the bounds
            g = inverted_gradient(g_a * actor.out_scale, u) * actor.out_k
        else:
            g = _aten.tanh_backward(g_a * self._out_gain, t)  # through tanh(k o) * scale
        if self.preact_penalty > 0:  # d(p * mean_b sum_j u^2)/do = 2 p u k / B
            g = g + u * actor.out_k * (2.0 * self.preact_penalty / u.shape[0])
        torch.mm(g.t(), h_last, out=grads[id(actor.out.weight)])
        torch.sum(g, 0, out=grads[id(actor.out.bias)])
        g = torch.mm(g, actor.out.weight)
        layers = self._layers[id(actor)]
        for i in range(len(layers) - 1, -1, -1):
            layer = layers[i]
            h_in, z, mean, rstd, out = saved[i]
            g = _act_backward(self.act, g, out)
            if layer.norm is not None:
                g, gw, gb = _aten.native_layer_norm_backward(
                    g, z, [z.shape[1]], mean, rstd, layer.norm.weight, layer.norm.bias,
                    [True, True, True])
                grads[id(layer.norm.weight)].copy_(gw)
                grads[id(layer.norm.bias)].copy_(gb)
            torch.mm(g.t(), h_in, out=grads[id(layer.lin.weight)])
            torch.sum(g, 0, out=grads[id(layer.lin.bias)])
            if i > 0:
                g = torch.mm(g, layer.lin.weight)

    def _actor_g_q(self, q: torch.Tensor) -> torch.Tensor:
        """d(-mean q)/dq: a constant per batch size, built once."""
        g = getattr(self, "_g_q", None)
        if g is None or g.shape != q.shape:
            g = self._g_q = torch.full_like(q, -1.0 / q.shape[0])
        return g

    # ---------------------------------------------------------------- the update

    def step_replay(self, buffer: ReplayBuffer, generator: torch.Generator) -> torch.Tensor:
        """One update on a minibatch drawn from ``buffer`` with ``generator`` (the same draw
        as ``buffer.sample``; the native backend gathers the rows itself)."""
        if self._native is not None:
            return self._native.step_indices(  # type: ignore[attr-defined]
                *self._native_step_args(buffer, generator))
        b = buffer.sample(generator)
        return self.step(b.obs, b.action, b.reward, b.next_obs, b.terminated)

    def begin_step_replay(self, buffer: ReplayBuffer, generator: torch.Generator) -> bool:
        """:meth:`step_replay` on the native backend's own thread: the minibatch is drawn and
        gathered now (``buffer`` may be written as soon as this returns), the update runs
        meanwhile and :meth:`wait` returns its losses. False (nothing started) without the
        native backend. Until :meth:`wait`, the parameters, moments and targets are the
        update's: read nothing of them (the native calls of this object wait by
        themselves)."""
        if self._native is None:
            return False
        self._native.step_indices_begin(  # type: ignore[attr-defined]
            *self._native_step_args(buffer, generator))
        return True

    def _native_step_args(self, buffer: ReplayBuffer, generator: torch.Generator
                          ) -> tuple[object, ...]:
        """The next native step's arguments: the minibatch's rows (the same draw as
        ``buffer.sample``), the replay storage and the Adam step counts, counted on."""
        idx = buffer.sample_indices(generator)
        self.critic_opt.steps += 1
        self.actor_opt.steps += 1
        return (idx, *buffer.storage(), self.actor_opt.steps, self.critic_opt.steps)

    def wait(self) -> torch.Tensor:
        """The losses of the update :meth:`begin_step_replay` started, once it is done
        (re-raises its error); tensor([critic_loss, actor_loss, q_mean])."""
        assert self._native is not None, "wait() without the native backend"
        return self._native.step_wait()  # type: ignore[attr-defined]

    def set_learning_rates(self, actor_lr: float, critic_lr: float) -> None:
        """The Adam learning rates of the following updates (either backend)."""
        self.actor_opt.lr, self.critic_opt.lr = float(actor_lr), float(critic_lr)
        if self._native is not None:
            self._native.set_learning_rates(actor_lr, critic_lr)  # type: ignore[attr-defined]

    def keep_grads(self, on: bool = True) -> None:
        """Make the native backend also write the weight gradients into ``actor_grad`` /
        ``critic_grad`` (for tests; it normally keeps each block of them in cache only, and
        the flat buffers then hold just the bias and layer norm gradients)."""
        if self._native is not None:
            self._native.set_keep_grads(on)  # type: ignore[attr-defined]

    def actor_forward_native(self, flat: torch.Tensor, x: torch.Tensor) -> torch.Tensor | None:
        """mu(x) by the native backend for the actor whose flat parameters are ``flat`` (the
        online actor's ``actor_flat`` or a copy's, same layout); None without it."""
        if self._native is None:
            return None
        return self._native.actor(flat, x)  # type: ignore[attr-defined]

    @torch.no_grad()
    def step(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
             next_obs: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        """One update; returns tensor([critic_loss, actor_loss, q_mean]) (the native backend
        reuses that tensor: read it before the next update)."""
        if self._native is not None:
            self.critic_opt.steps += 1
            self.actor_opt.steps += 1
            return self._native.step(obs, action, reward, next_obs, terminated,  # type: ignore[attr-defined]
                                     self.actor_opt.steps, self.critic_opt.steps)
        critic, batch = self.critic, obs.shape[0]
        # TD target from the target networks
        a2, _, _ = self.actor_forward(self.actor_target, next_obs, keep=False)
        q2, _ = self.critic_forward(self.critic_target, next_obs, a2)
        y = torch.addcmul(reward, 1.0 - terminated, q2, value=self.gamma)

        # critic: L = mean((q - y)^2)
        q, hs = self.critic_forward(critic, obs, action)
        diff = q - y
        g_z2 = self._critic_backward_to_z2(diff * (2.0 / batch), hs, self._cg)
        torch.mm(g_z2.t(), hs[2], out=self._cg[id(critic.l2.weight)])
        torch.sum(g_z2, 0, out=self._cg[id(critic.l2.bias)])
        g_h1 = torch.mm(g_z2, critic.l2.weight[:, :self.h1])
        g_z1 = _act_backward(self.act, g_h1, hs[1])
        torch.mm(g_z1.t(), hs[0], out=self._cg[id(critic.l1.weight)])
        torch.sum(g_z1, 0, out=self._cg[id(critic.l1.bias)])
        self.critic_opt.step()  # also moves the target critic (not used again this update)

        # actor: L = -mean(Q(s, mu(s))) through the updated critic; only dQ/da is needed
        a_mu, saved, t = self.actor_forward(self.actor, obs, keep=True)
        q_mu, hs_mu = self.critic_forward(critic, obs, a_mu)
        g_q = self._actor_g_q(q_mu)
        g_z2 = self._critic_backward_to_z2(g_q, hs_mu, None)
        g_a = torch.mm(g_z2, critic.l2.weight[:, self.h1:])
        self._actor_backward(g_a, saved, t)
        self.actor_opt.step()  # also moves the target actor
        loss_mu = -q_mu.mean()
        if self.preact_penalty > 0:
            u = saved[-1][1]
            loss_mu = loss_mu + self.preact_penalty * (u * u).sum(dim=1).mean()
        return torch.stack((torch.mean(diff * diff), loss_mu, q.mean()))
