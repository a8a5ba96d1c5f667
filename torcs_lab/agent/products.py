"""The matrix products of one DDPG update: the list the floor of ``bench update`` times.

``update_products`` lists every product of one update of the fused/native update (forward
and backward of the target actor and critic, the critic, the updated critic and the actor),
with the shapes, transposes and leading dimensions the native update uses: its weight
gradients are formed in blocks of ``WGRAD_BLOCK_FLOATS`` floats, so one weight gradient is
several products. A test checks the list against the native update's own log of its calls
and against torch's FLOP counter.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple


class Product(NamedTuple):
    """One row-major matrix product C (m x n) = op(A) (m x k) @ op(B) (k x n) of the update
    (``ta``/``tb``: A/B stored transposed; ``lda``/``ldb``/``ldc``: the row strides)."""

    ta: bool
    tb: bool
    m: int
    n: int
    k: int
    lda: int
    ldb: int
    ldc: int
    what: str

    @property
    def flops(self) -> int:
        return 2 * self.m * self.n * self.k


WGRAD_BLOCK_FLOATS = 16384


def update_products(obs_dim: int, action_dim: int, actor_hidden: Sequence[int],
                    critic_hidden: Sequence[int], batch: int,
                    block_floats: int = WGRAD_BLOCK_FLOATS) -> list[Product]:
    """The matrix products of one fused update, in the order the native update runs them
    (the Python update runs the same ones, some in another order): forward passes of the
    target actor and critic on s', the actor on s, the critic on (s, a), its backward pass
    with weight gradients, the updated critic on (s, mu(s)), its backward pass to dQ/da only
    (the action joins at the critic's second layer), the actor's backward pass.

    A linear layer ``out x in`` on ``B`` rows is ``X W^T`` forward (B x out, inner in),
    ``G^T X`` for its weight gradient (out x in, inner B; in blocks of rows, see
    ``WGRAD_BLOCK_FLOATS``) and ``G W`` for its input gradient (B x in, inner out). The
    critic's first layer writes into the ``[h1, a]`` concatenation, so its output stride is
    ``h1 + action_dim``; dL/dh1 and dQ/da read column blocks of W2.
    """
    B, A = int(batch), int(action_dim)
    ah, ch = [int(h) for h in actor_hidden], [int(h) for h in critic_hidden]
    h1, wc = ch[0], ch[0] + A
    c_in = [obs_dim, wc, *ch[1:-1]]  # inputs of critic layers 0, 1, 2, ...
    a_in = [obs_dim, *ah[:-1]]
    out: list[Product] = []

    def fwd(rows: int, o: int, i: int, ldc: int, what: str) -> None:
        out.append(Product(False, True, rows, o, i, i, i, ldc, what))

    def wgrad(o: int, i: int, ldi: int, what: str) -> None:  # in blocks of rows of W
        rows = max(1, block_floats // i)
        for r0 in range(0, o, rows):
            rb = min(rows, o - r0)
            tag = what if rb == o else f"{what}, rows {r0}-{r0 + rb - 1}"
            out.append(Product(True, False, rb, i, B, o, ldi, i, tag))

    def igrad(i: int, o: int, ldw: int, what: str) -> None:
        out.append(Product(False, False, B, i, o, o, ldw, i, what))

    def actor_fwd(net: str) -> None:
        for li, (i, o) in enumerate(zip(a_in, ah, strict=True)):
            fwd(B, o, i, o, f"{net} layer {li} forward")
        fwd(B, A, ah[-1], A, f"{net} output forward")

    def critic_fwd(net: str) -> None:
        fwd(B, h1, obs_dim, wc, f"{net} layer 0 forward")
        for k in range(1, len(ch)):
            fwd(B, ch[k], c_in[k], ch[k], f"{net} layer {k} forward")
        fwd(B, 1, ch[-1], 1, f"{net} output forward")

    def critic_bwd(weight_grads: bool) -> None:  # per layer: input grad, then weight grad
        tag = "critic" if weight_grads else "critic (actor step)"
        igrad(ch[-1], 1, ch[-1], f"{tag} output input grad")
        if weight_grads:
            wgrad(1, ch[-1], ch[-1], f"{tag} output weight grad")
        for k in range(len(ch) - 1, 0, -1):
            if k >= 2:
                igrad(c_in[k], ch[k], c_in[k], f"{tag} layer {k} input grad")
            elif weight_grads:
                igrad(h1, ch[1], wc, f"{tag} layer 1 grad of h1")
            else:
                igrad(A, ch[1], wc, f"{tag} layer 1 grad of the action (dQ/da)")
                return
            if weight_grads:
                wgrad(ch[k], c_in[k], c_in[k], f"{tag} layer {k} weight grad")
        wgrad(h1, obs_dim, obs_dim, f"{tag} layer 0 weight grad")

    def actor_bwd() -> None:
        igrad(ah[-1], A, ah[-1], "actor output input grad")
        wgrad(A, ah[-1], ah[-1], "actor output weight grad")
        for li in range(len(ah) - 1, -1, -1):
            if li > 0:
                igrad(a_in[li], ah[li], a_in[li], f"actor layer {li} input grad")
            wgrad(ah[li], a_in[li], a_in[li], f"actor layer {li} weight grad")

    actor_fwd("target actor")
    critic_fwd("target critic")
    actor_fwd("actor")
    critic_fwd("critic")
    critic_bwd(True)
    critic_fwd("updated critic")
    critic_bwd(False)
    actor_bwd()
    return out
