"""When a run takes a second core for its update thread (torcs_lab.training.cores)."""

from __future__ import annotations

import pytest

from torcs_lab.training import cores
from torcs_lab.training.cores import ENV_RUNS_AT_ONCE, ENV_UPDATE_THREAD, update_thread_wanted


@pytest.mark.parametrize(("cpus", "runs", "wanted"),
                         [(2, 1, True), (2, 2, False), (4, 2, True), (1, 1, False),
                          (16, 8, True), (16, 9, False)])
def test_auto_wants_two_cores_per_run(monkeypatch: pytest.MonkeyPatch, cpus: int, runs: int,
                                      wanted: bool) -> None:
    monkeypatch.setenv(ENV_UPDATE_THREAD, "auto")
    monkeypatch.setattr(cores, "usable_cpus", lambda: cpus)
    monkeypatch.setenv(ENV_RUNS_AT_ONCE, str(runs))
    assert update_thread_wanted() is wanted
    monkeypatch.delenv(ENV_RUNS_AT_ONCE)
    assert update_thread_wanted(runs) is wanted  # told instead of read


def test_auto_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_UPDATE_THREAD, raising=False)
    monkeypatch.setattr(cores, "usable_cpus", lambda: 2)
    assert update_thread_wanted(1) is True  # a lone run on two cores
    assert update_thread_wanted(2) is False  # two runs share them


def test_on_and_off_override(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cores, "usable_cpus", lambda: 1)
    monkeypatch.setenv(ENV_UPDATE_THREAD, "ON")
    assert update_thread_wanted(4) is True
    monkeypatch.setattr(cores, "usable_cpus", lambda: 64)
    monkeypatch.setenv(ENV_UPDATE_THREAD, "off")
    assert update_thread_wanted(1) is False


@pytest.mark.parametrize(("var", "value", "says"),
                         [(ENV_UPDATE_THREAD, "sometimes", "allowed auto, on, off"),
                          (ENV_RUNS_AT_ONCE, "two", "positive integer"),
                          (ENV_RUNS_AT_ONCE, "0", "positive integer")])
def test_bad_values_name_the_variable(monkeypatch: pytest.MonkeyPatch, var: str, value: str,
                                      says: str) -> None:
    monkeypatch.setenv(ENV_UPDATE_THREAD, "auto")
    monkeypatch.setenv(var, value)
    with pytest.raises(ValueError, match=f"{var}=.*{says}"):
        update_thread_wanted()


def test_the_local_executor_tells_its_workers(monkeypatch: pytest.MonkeyPatch) -> None:
    """run_runs(workers=K) sets the count for the processes it spawns, and only for them."""
    import multiprocessing as mp

    from torcs_lab.experiments import runner

    seen: list[str | None] = []

    class Spawned:
        def __init__(self, *a: object, **kw: object) -> None:
            pass

        def start(self) -> None:
            import os

            seen.append(os.environ.get(ENV_RUNS_AT_ONCE))

        def is_alive(self) -> bool:
            return False

        def join(self) -> None:
            pass

    real = mp.get_context

    class Ctx:
        def __init__(self) -> None:
            self._real = real("spawn")

        def Queue(self) -> object:  # noqa: N802 - multiprocessing's name
            return self._real.Queue()

        Process = Spawned

    monkeypatch.setattr(mp, "get_context", lambda _kind: Ctx())
    monkeypatch.delenv(ENV_RUNS_AT_ONCE, raising=False)
    runner.run_runs("sqlite://", [], workers=3)
    assert seen == ["3", "3", "3"]
    import os

    assert ENV_RUNS_AT_ONCE not in os.environ


def test_environment_puts_a_previous_value_back(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    monkeypatch.setenv(ENV_UPDATE_THREAD, "on")
    with cores.environment(ENV_UPDATE_THREAD, "off"):
        assert os.environ[ENV_UPDATE_THREAD] == "off"
    assert os.environ[ENV_UPDATE_THREAD] == "on"
