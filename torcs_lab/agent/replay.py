"""Uniform experience replay over preallocated arrays.

Rows live in numpy arrays (a row write per env step is ~1 us) that share memory with torch
tensors, so sampling is ``randint`` + ``index_select(out=...)`` into preallocated batch
tensors: no allocation per update. ``terminated`` (a real end: crash, turned around) and
``truncated`` (time limit) are stored separately; only ``terminated`` stops bootstrapping.

With a crash memory (``crash_rows`` > 0, ``AgentConfig.crash_replay``) the arrays hold a
second ring after the ordinary one: ``remember_last`` copies the newest rows there (the
agent calls it when an episode ends terminated) and ``crash_draw`` rows of each minibatch
come from it (``set_crash_draw`` changes how many, for a share that follows the crashes).
Both rings live in the same arrays, so a consumer that gathers rows itself (the native
update) needs nothing new.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class Batch:
    """One sampled minibatch (tensors are reused by the next ``sample``)."""

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor  # (B, 1)
    next_obs: torch.Tensor
    terminated: torch.Tensor  # (B, 1), 1.0 for a real terminal state
    truncated: torch.Tensor  # (B, 1)


_FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "truncated")


@dataclass(frozen=True)
class ReplayMirror:
    """How a transition looks driven mirror-wise (left and right swapped): observation dim
    ``i`` of the mirrored row is ``obs_sign[i] * obs[obs_perm[i]]``, action dim ``j`` is
    ``action_sign[j] * action[j]``. Built by ``ObservationBuilder.mirror`` and
    ``torcs_lab.training.parts.make_mirror``; the agent stores both rows
    (``DDPGAgent.mirror``)."""

    obs_perm: np.ndarray
    obs_sign: np.ndarray
    action_sign: np.ndarray

    def obs(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float32)[self.obs_perm] * self.obs_sign).astype(
            np.float32, copy=False)

    def action(self, a: np.ndarray) -> np.ndarray:
        return (np.asarray(a, dtype=np.float32) * self.action_sign).astype(np.float32,
                                                                            copy=False)


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions with uniform sampling."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, batch_size: int,
                 device: torch.device | str = "cpu", crash_rows: int = 0,
                 crash_draw: int = 0) -> None:
        if capacity <= 0:
            raise ValueError(f"replay capacity = {capacity}: must be > 0")
        if crash_rows < 0 or not 0 <= crash_draw < batch_size or (crash_draw > 0) != (
                crash_rows > 0):
            raise ValueError(f"crash memory of {crash_rows} rows drawing {crash_draw} of "
                             f"{batch_size}: both > 0 (fewer than the batch) or both 0")
        self.capacity = int(capacity)
        self.crash_capacity = int(crash_rows)
        self.crash_draw = int(crash_draw)
        self.crash_pos = 0
        self.crash_size = 0
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.batch_size = int(batch_size)
        self.device = torch.device(device)
        widths = {"obs": obs_dim, "action": action_dim, "reward": 1, "next_obs": obs_dim,
                  "terminated": 1, "truncated": 1}
        rows = self.capacity + self.crash_capacity
        self._np = {k: np.zeros((rows, w), dtype=np.float32) for k, w in widths.items()}
        self._t = {k: torch.from_numpy(v) for k, v in self._np.items()}
        pin = self.device.type == "cuda"
        self._out = {k: torch.empty((self.batch_size, w), dtype=torch.float32, pin_memory=pin)
                     for k, w in widths.items()}
        self._idx = torch.empty(self.batch_size, dtype=torch.int64)
        self._crash_idx = torch.empty(self.crash_draw, dtype=torch.int64)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
            terminated: bool, truncated: bool) -> None:
        i = self.pos
        n = self._np
        n["obs"][i] = obs
        n["action"][i] = action
        n["reward"][i, 0] = reward
        n["next_obs"][i] = next_obs
        n["terminated"][i, 0] = 1.0 if terminated else 0.0
        n["truncated"][i, 0] = 1.0 if truncated else 0.0
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def remember_last(self, n: int) -> None:
        """Copy the newest ``n`` rows of the ordinary ring (at most what it holds) into the
        crash memory, oldest first; a no-op without one."""
        n = min(int(n), self.size, self.crash_capacity)
        if n <= 0:
            return
        src = (self.pos - n + np.arange(n)) % self.capacity
        dst = self.capacity + (self.crash_pos + np.arange(n)) % self.crash_capacity
        for arr in self._np.values():
            arr[dst] = arr[src]
        self.crash_pos = (self.crash_pos + n) % self.crash_capacity
        self.crash_size = min(self.crash_size + n, self.crash_capacity)

    def sample(self, generator: torch.Generator) -> Batch:
        """A uniform minibatch of ``batch_size`` rows (with replacement)."""
        self.sample_indices(generator)
        for k in _FIELDS:
            torch.index_select(self._t[k], 0, self._idx, out=self._out[k])
        if self.device.type != "cpu":
            return Batch(**{k: self._out[k].to(self.device) for k in _FIELDS})
        return Batch(**self._out)

    def sample_indices(self, generator: torch.Generator) -> torch.Tensor:
        """The row indices ``sample`` would copy out (the same draw from ``generator``):
        uniform over the ordinary ring, and once the crash memory holds rows, its
        ``crash_draw`` last ones uniform over that."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        k = self.crash_draw
        if self.crash_size == 0 or k == 0:
            return torch.randint(0, self.size, (self.batch_size,), generator=generator,
                                 out=self._idx)
        torch.randint(0, self.size, (self.batch_size - k,), generator=generator,
                      out=self._idx[:-k])
        crash_idx = self._crash_idx[:k]
        torch.randint(0, self.crash_size, (k,), generator=generator, out=crash_idx)
        torch.add(crash_idx, self.capacity, out=self._idx[-k:])
        return self._idx

    def set_crash_draw(self, k: int) -> None:
        """Draw ``k`` rows of each minibatch from the crash memory from now on: 0 (none) up
        to the ``crash_draw`` it was built with (``CrashReplay.follow``)."""
        if not 0 <= int(k) <= len(self._crash_idx):
            raise ValueError(f"crash memory draw of {k} rows: must be 0 to "
                             f"{len(self._crash_idx)}")
        self.crash_draw = int(k)

    def storage(self) -> tuple[torch.Tensor, ...]:
        """The whole (capacity, width) CPU tensors of obs, action, reward, next_obs and
        terminated (shared with the arrays ``add`` writes): for a consumer that gathers rows
        itself."""
        return tuple(self._t[k] for k in ("obs", "action", "reward", "next_obs", "terminated"))

    def sample_obs(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` uniformly drawn stored observations (for parameter-noise adaptation)."""
        idx = torch.randint(0, self.size, (n,), generator=generator)
        return self._t["obs"].index_select(0, idx).to(self.device)

    def state_dict(self) -> dict[str, object]:
        n = self.size
        out: dict[str, object] = {"capacity": self.capacity, "pos": self.pos, "size": n,
                                  **{k: self._t[k][:n].clone() for k in _FIELDS}}
        if self.crash_capacity:
            lo, hi = self.capacity, self.capacity + self.crash_size
            out["crash"] = {"capacity": self.crash_capacity, "pos": self.crash_pos,
                            "size": self.crash_size,
                            **{k: self._t[k][lo:hi].clone() for k in _FIELDS}}
        return out

    def load_state_dict(self, state: dict[str, object]) -> None:
        if int(state["capacity"]) != self.capacity:  # type: ignore[arg-type]
            raise ValueError(f"replay capacity in checkpoint {state['capacity']} != "
                             f"{self.capacity}")
        n = int(state["size"])  # type: ignore[arg-type]
        for k in _FIELDS:
            src = state[k]
            assert isinstance(src, torch.Tensor)
            self._t[k][:n].copy_(src)
        self.size = n
        self.pos = int(state["pos"])  # type: ignore[arg-type]
        crash = state.get("crash")
        capacity = int(crash["capacity"]) if isinstance(crash, dict) else 0
        if capacity != self.crash_capacity:
            raise ValueError(f"crash memory of {capacity} rows in checkpoint != "
                             f"{self.crash_capacity}")
        if isinstance(crash, dict):
            m = int(crash["size"])
            for k in _FIELDS:
                self._t[k][self.capacity:self.capacity + m].copy_(crash[k])
            self.crash_size = m
            self.crash_pos = int(crash["pos"])
