"""Checks of what `run`/`queue`/`worker` were asked, before anything is queued."""

from __future__ import annotations


class RunRequestError(ValueError):
    """Bad input to `run`/`queue`/`worker`, found before anything is queued."""


def check_run_request(*, workers: int | None = None, seeds: list[int] | None = None,
                      steps: int | None = None, device: str | None = None,
                      db_url: str | None = None, max_attempts: int | None = None,
                      stale_after_s: float | None = None) -> None:
    """Validate what a command was given before it queues or trains anything; raises
    ``RunRequestError`` (or the database's ``DatabaseUrlError``) with one line."""
    if workers is not None and workers < 1:
        raise RunRequestError(f"--workers {workers}: need at least 1 worker process")
    if seeds is not None:
        if not seeds:
            raise RunRequestError("--seeds: give at least one seed")
        bad = [s for s in seeds if s < 0]
        if bad:
            raise RunRequestError(f"--seeds: seeds are non-negative integers, got {bad[0]}")
        dup = sorted({s for s in seeds if seeds.count(s) > 1})
        if dup:
            raise RunRequestError(f"--seeds: seed {dup[0]} is given twice")
    if steps is not None and steps <= 0:
        raise RunRequestError(f"--steps {steps}: must be a positive number of control steps")
    if device is not None:
        if device not in ("cpu", "cuda", "auto") and not device.startswith("cuda:"):
            raise RunRequestError(f"--device {device!r}: allowed: cpu, cuda, auto")
        if device.startswith("cuda"):
            from torcs_lab.agent.ddpg import resolve_device  # imports torch: only for cuda

            try:
                resolve_device(device)
            except ValueError as e:
                raise RunRequestError(f"--device {device}: {e}") from None
    if max_attempts is not None and max_attempts < 1:
        raise RunRequestError(f"--max-attempts {max_attempts}: must be at least 1")
    if stale_after_s is not None and not stale_after_s > 0:
        raise RunRequestError(f"--stale-after {stale_after_s}: must be a positive number of "
                              "seconds")
    from torcs_lab.db.engine import check_db_url

    check_db_url(db_url)
