"""Whether a training run may take a second core for its update thread.

With the update thread (``DDPGTrainer(update_thread=True)``) a run keeps two threads busy: the
learner, and the loop that talks to TORCS and then waits, spinning, for the learner (a
sleeping thread wakes 0.2-0.4 ms late on a VM, a large share of a 2-4 ms step). That pays only
while every run has two cores; runs that share cores are faster with the update on the loop's
own thread. ``TORCS_LAB_UPDATE_THREAD`` = ``auto`` (the default) uses the thread when the CPUs
this process may run on are at least twice the runs training at once on this machine:
``TORCS_LAB_RUNS_AT_ONCE``, which the local executor sets for its worker processes
(``--workers``), else 1; ``on`` forces the thread, ``off`` keeps the update on the loop's
thread. Two separate ``torcs-lab run`` commands on one machine do not know of each other:
give them ``TORCS_LAB_UPDATE_THREAD=off``, or run them as one command with ``--workers``.

``auto`` by default since it won in every call on a 2-core AMD EPYC Zen 4 VM (2026-12-21,
docs/benchmarks.md: 1.03-1.18x the update on the loop's thread, interleaved in one process,
five calls; 2.24x the pre-issue-10 code end to end against 1.91x) and by ~1.04x over eight
calls on a Zen 3 VM (0.91-1.06x), where it had been off for a while.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

ENV_UPDATE_THREAD = "TORCS_LAB_UPDATE_THREAD"
ENV_RUNS_AT_ONCE = "TORCS_LAB_RUNS_AT_ONCE"
CHOICES = ("auto", "on", "off")
DEFAULT = "auto"


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; the machine's count elsewhere)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def update_thread_wanted(runs_at_once: int | None = None) -> bool:
    """The ``update_thread`` a trainer uses when not told (see the module docstring).
    Raises ``ValueError`` naming the variable for a value that is not on/off/auto or a
    count that is not a positive integer."""
    choice = os.environ.get(ENV_UPDATE_THREAD, DEFAULT).strip().lower() or DEFAULT
    if choice not in CHOICES:
        raise ValueError(f"{ENV_UPDATE_THREAD}={choice!r}: allowed {', '.join(CHOICES)}")
    if choice != "auto":
        return choice == "on"
    if runs_at_once is None:
        raw = os.environ.get(ENV_RUNS_AT_ONCE, "1").strip() or "1"
        try:
            runs_at_once = int(raw)
        except ValueError:
            raise ValueError(f"{ENV_RUNS_AT_ONCE}={raw!r}: want a positive integer") from None
        if runs_at_once < 1:
            raise ValueError(f"{ENV_RUNS_AT_ONCE}={raw!r}: want a positive integer")
    return usable_cpus() >= 2 * runs_at_once


@contextlib.contextmanager
def environment(name: str, value: str) -> Iterator[None]:
    """``os.environ[name] = value`` for the ``with`` block, then as it was (the local
    executor's count for the workers it spawns; a Ray task's setting, whose worker process
    Ray reuses for later tasks)."""
    before = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = before
