"""Actor and critic networks (paper section 3, Figure 2).

Actor: state -> Linear 300 -> norm -> act -> Linear 400 -> norm -> act -> Linear n_actions,
each output squashed into its action bounds (TORCS: steer tanh, accel/brake sigmoid), or
clipped into them with inverting gradients (``clip``, Hausknecht & Stone 2016).
Critic: state -> Linear 300 -> act; [h, action] -> Linear 600 -> act -> Linear 1 (one Q value),
optionally with a LayerNorm before each hidden activation (``critic_norm``; beyond the paper).

Hidden layers keep PyTorch's default Linear init, which is uniform in +-1/sqrt(fan_in) for
weights and biases as in Lillicrap et al. (2015); with SELU they get LeCun-normal weights and
zero biases (Klambauer et al. 2017), which self-normalisation needs. Output layers are uniform
in +-final_init (3e-3) so initial actions sit near the middle of their range and Q near 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU, "selu": nn.SELU, "tanh": nn.Tanh, "elu": nn.ELU,
}
OUTPUT_KINDS = ("tanh", "sigmoid", "clip")  # how an output is bounded


def _activation(name: str) -> nn.Module:
    try:
        return _ACTIVATIONS[name]()
    except KeyError:
        raise ValueError(f"activation {name!r}; allowed: {', '.join(_ACTIVATIONS)}") from None


def _init_hidden(layer: nn.Linear, activation: str) -> None:
    if activation == "selu":
        nn.init.normal_(layer.weight, 0.0, 1.0 / math.sqrt(layer.in_features))
        nn.init.zeros_(layer.bias)
    # otherwise PyTorch's default: U(+-1/sqrt(fan_in)) for weight and bias (Lillicrap et al.)


def _init_final(layer: nn.Linear, bound: float) -> None:
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.uniform_(layer.bias, -bound, bound)


def _norm(kind: str, width: int) -> nn.Module | None:
    if kind == "layer":
        return nn.LayerNorm(width)
    if kind == "batch":
        return nn.BatchNorm1d(width)
    if kind == "none":
        return None
    raise ValueError(f"norm {kind!r}; allowed: layer, batch, none")


def output_affine(kinds: Sequence[str], low: Sequence[float], high: Sequence[float]
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(k, scale, offset) so that ``tanh(k * x) * scale + offset`` maps x into [low, high]
    (``clip``: ``clamp(k * x, -1, 1) * scale + offset``).

    sigmoid(x) = (tanh(x / 2) + 1) / 2, so tanh and sigmoid outputs share one fused expression.
    """
    k, scale, offset = [], [], []
    for i, (kind, lo, hi) in enumerate(zip(kinds, low, high, strict=True)):
        if kind not in OUTPUT_KINDS:
            raise ValueError(f"output_activations[{i}] = {kind!r}; allowed: "
                             f"{', '.join(OUTPUT_KINDS)}")
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ValueError(f"action dim {i}: bounds [{lo}, {hi}] must be finite with high > low")
        k.append(0.5 if kind == "sigmoid" else 1.0)
        scale.append((hi - lo) / 2.0)
        offset.append((hi + lo) / 2.0)
    as_t = lambda v: torch.tensor(v, dtype=torch.float32)  # noqa: E731
    return as_t(k), as_t(scale), as_t(offset)


class InvertingClip(torch.autograd.Function):
    """``clamp(u, -1, 1)`` forward; backward, the inverting gradients of Hausknecht & Stone
    (2016, section 4.3.3): a gradient that would raise u is scaled by (1 - u) / 2, one that
    would lower it by (u + 1) / 2. Inside the range a step shrinks as u nears the bound it
    heads for, and outside the range the scale turns negative and pushes u back, so an
    output can never settle beyond its bound, as a tanh's argument does (where its gradient
    is gone). Loss gradients: g < 0 raises u."""

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, u: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(u)
        return u.clamp(-1.0, 1.0)

    @staticmethod
    def backward(ctx: torch.autograd.function.FunctionCtx,  # type: ignore[override]
                 g: torch.Tensor) -> torch.Tensor:
        (u,) = ctx.saved_tensors  # type: ignore[attr-defined]
        return inverted_gradient(g, u)


def inverted_gradient(g: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """dL/du from dL/dt for t = clamp(u, -1, 1) under inverting gradients (``InvertingClip``)."""
    return g * torch.where(g < 0, 1.0 - u, 1.0 + u) * 0.5


class Actor(nn.Module):
    """Deterministic policy mu(s): normalised hidden layers, bounded outputs."""

    def __init__(self, obs_dim: int, action_kinds: Sequence[str], low: Sequence[float],
                 high: Sequence[float], hidden: Sequence[int] = (300, 400),
                 activation: str = "relu", norm: str = "layer", final_init: float = 3e-3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        d = obs_dim
        for h in hidden:
            lin = nn.Linear(d, h)
            _init_hidden(lin, activation)
            layers.append(lin)
            n = _norm(norm, h)
            if n is not None:
                layers.append(n)
            layers.append(_activation(activation))
            d = h
        self.body = nn.Sequential(*layers)
        self.out = nn.Linear(d, len(action_kinds))
        _init_final(self.out, final_init)
        k, scale, offset = output_affine(action_kinds, low, high)
        self.register_buffer("out_k", k)
        self.register_buffer("out_scale", scale)
        self.register_buffer("out_offset", offset)
        clip = [kind == "clip" for kind in action_kinds]
        self.clip_all = all(clip)
        self.clip_any = any(clip)
        self.register_buffer("out_clip", torch.tensor(clip, dtype=torch.bool), persistent=False)

    def pre_activation(self, obs: torch.Tensor) -> torch.Tensor:
        """u, the argument of the bounded outputs' tanh or clip (what ``preact_penalty``
        keeps small)."""
        return self.out(self.body(obs)) * self.out_k

    def bound(self, u: torch.Tensor) -> torch.Tensor:
        """The action of pre-activation ``u``."""
        if not self.clip_any:
            t = torch.tanh(u)
        elif self.clip_all:
            t = InvertingClip.apply(u)
        else:
            t = torch.where(self.out_clip, InvertingClip.apply(u), torch.tanh(u))
        return t * self.out_scale + self.out_offset

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.bound(self.pre_activation(obs))


class Critic(nn.Module):
    """Q(s, a) -> one value; the action joins at the second hidden layer (paper Figure 2).

    ``norm``: ``none`` (the paper's critic) or ``layer``, a LayerNorm after each hidden
    Linear, before its activation (``AgentConfig.critic_norm``)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: Sequence[int] = (300, 600),
                 activation: str = "relu", final_init: float = 3e-3,
                 norm: str = "none") -> None:
        super().__init__()
        if len(hidden) < 2:
            raise ValueError(f"critic_hidden = {list(hidden)}: needs at least two widths")
        if norm not in ("none", "layer"):
            raise ValueError(f"critic_norm {norm!r}; allowed: none, layer")
        self.l1 = nn.Linear(obs_dim, hidden[0])
        self.l2 = nn.Linear(hidden[0] + action_dim, hidden[1])

        def normed(width: int) -> list[nn.Module]:
            n = _norm(norm, width)
            return [n, _activation(activation)] if n is not None else [_activation(activation)]

        rest: list[nn.Module] = normed(hidden[1])
        d = hidden[1]
        for h in hidden[2:]:
            lin = nn.Linear(d, h)
            _init_hidden(lin, activation)
            rest += [lin, *normed(h)]
            d = h
        for lin in (self.l1, self.l2):
            _init_hidden(lin, activation)
        # one module (the state dict of the paper's critic keeps its keys: act1 has none)
        self.act1 = nn.Sequential(*normed(hidden[0])) if norm != "none" \
            else _activation(activation)
        self.rest = nn.Sequential(*rest)
        self.out = nn.Linear(d, 1)
        _init_final(self.out, final_init)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        h = self.act1(self.l1(obs))
        h = self.rest(self.l2(torch.cat((h, action), dim=1)))
        return self.out(h)
