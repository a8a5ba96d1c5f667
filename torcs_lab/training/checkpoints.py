"""Checkpoint files of a run: the agent's (``agent.save``) plus the trainer's state.

In ``ctx.checkpoint_dir`` (the runner's ``runs/run<ID>-<UID12>/``, one folder per run
of one database):

- ``latest.pt`` + ``latest.state.json``: written every ``checkpoint_every`` episodes
  (counted from the run's first episode), at the end of the run and when it is
  stopped; ``latest.pt`` includes the replay buffer so that a resumed run continues
  exactly where it stopped.
- ``previous.pt`` + ``previous.state.json``: the ``latest`` pair before the last
  write. A resume whose ``latest`` is damaged falls back to it, with a warning.
- ``best.pt`` + ``best.state.json``: the agent at the regular checkpoint with the best
  smoothed return (mean of the last SMOOTHING_EPISODES = 20 episode returns), without the
  replay buffer.
- ``run.json``: whose folder this is (run name, run uid, database), written by the
  runner (``torcs_lab.experiments.queue.prepare_start``).

A checkpoint is written as a unit: the agent to a temporary file (fsync), its SHA-256
and size into the state (temporary file, fsync), the old pair renamed to ``previous``,
then both renames; a crash at any moment leaves a complete ``latest`` or a complete
``previous``. The state file holds the episode index, the global step counter, the
track RNG state, the smoothing window, the run's uid and config hash (a resume or an
evaluation of another run's or another config's checkpoint is refused) and the agent
file's digest (a damaged or mismatched agent file is noticed before torch reads it).
Agent files are read with ``weights_only=True``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torcs_lab.common.config import RunConfig

LATEST = "latest"
BEST = "best"
PREVIOUS = "previous"
EVAL_BEST = "eval-best"
"""The agent at the periodic evaluation that drove the training tracks best (see
``torcs_lab.common.summaries.evaluation_score``); without replay, written when one beats
the earlier ones."""
NAMED = (LATEST, BEST, PREVIOUS, EVAL_BEST)
"""The checkpoints ``--checkpoint`` takes by name."""
EVAL_AGENTS = "evals"  # the folder of every periodic evaluation's agent file
OWNER_FILE = "run.json"
STATE_FORMAT = 2  # 1: no format key, no uid, no digest (before migration 0004)


def eval_agent_path(checkpoint_dir: Path, step: int) -> Path:
    """The agent file (``training.agent_file``: actor and observation settings, ~0.5 MB)
    of the policy evaluated at ``step``: written at every periodic evaluation, so that an
    agent picked from the database afterwards (``scorecard --pick train-fastest``, any
    mark between ``eval-best`` and the end) can be driven and committed."""
    return Path(checkpoint_dir) / EVAL_AGENTS / f"step-{int(step)}.agent.pt"


class CheckpointError(Exception):
    """A checkpoint that cannot be used; the message is one line for the user."""


class CheckpointMissing(CheckpointError, FileNotFoundError):
    """There is no such checkpoint (no state file, or no agent file)."""


class CheckpointDamaged(CheckpointError):
    """The checkpoint's files are there but damaged (truncated, overwritten, mismatched)."""


class CheckpointMismatch(CheckpointError, ValueError):
    """The checkpoint belongs to another run (uid) or was written with another config."""


@dataclass
class TrainerState:
    """What the trainer needs besides the agent to continue a run."""

    episode: int = 0  # index of the next episode
    global_step: int = 0
    track_rng: dict[str, Any] = field(default_factory=dict)
    recent_returns: list[float] = field(default_factory=list)
    best_smoothed_return: float | None = None
    best_eval_score: list[float] | None = None  # (tracks lapped, mean m) of ``eval-best``
    config_hash: str = ""
    finished: bool = False
    run_uid: str = ""  # the run's ``runs.uid`` ("" outside the runner, and before 0004)
    agent_file: str = ""  # the agent file this state belongs with, its size and SHA-256
    agent_bytes: int = 0
    agent_sha256: str = ""
    format: int = STATE_FORMAT
    speed_limit_kmh: float | None = None  # the last training episode's (None: no limit,
    # or a state written before the speed limit existed)
    # an earned speed limit's open block (``training.speed_limit``): episodes driven under
    # the current limit since it was last judged, how many crashed, their speeds
    limit_block_episodes: int = 0
    limit_block_crashes: int = 0
    limit_block_speed_sum: float = 0.0

    def copy(self) -> TrainerState:
        return dataclasses.replace(self, track_rng=json.loads(json.dumps(self.track_rng)),
                                   recent_returns=list(self.recent_returns))


def agent_path(checkpoint_dir: Path, name: str) -> Path:
    return Path(checkpoint_dir) / f"{name}.pt"


def state_path(checkpoint_dir: Path, name: str) -> Path:
    return Path(checkpoint_dir) / f"{name}.state.json"


def _state_for(agent_file: Path) -> Path:
    """``.../latest.pt`` -> ``.../latest.state.json``."""
    return agent_file.with_name(f"{agent_file.stem}.state.json")


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def sha256_file(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _write_json(path: Path, data: dict[str, Any]) -> None:
    with open(path, "w") as f:
        f.write(json.dumps(data, indent=1))
        f.flush()
        os.fsync(f.fileno())


def save_state(checkpoint_dir: Path, name: str, state: TrainerState) -> Path:
    """Write ``<name>.state.json`` alone (atomically: temporary file, fsync, rename)."""
    path = state_path(checkpoint_dir, name)
    tmp = path.with_name(f".{path.name}.tmp")
    _write_json(tmp, asdict(state))
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    return path


def parse_state(data: Any, path: Path) -> TrainerState:
    if not isinstance(data, dict):
        raise CheckpointDamaged(f"checkpoint state {path} is damaged (not a JSON object)")
    known = {f.name for f in dataclasses.fields(TrainerState)}
    values = {k: v for k, v in data.items() if k in known}
    values.setdefault("format", 1)
    try:
        state = TrainerState(**values)
        state.episode, state.global_step = int(state.episode), int(state.global_step)
    except (TypeError, ValueError) as e:
        raise CheckpointDamaged(f"checkpoint state {path} is damaged ({e})") from None
    return state


def load_state(checkpoint_dir: Path, name: str = LATEST) -> TrainerState:
    """The trainer state of checkpoint ``name``; ``CheckpointMissing`` / ``CheckpointDamaged``
    (one line, naming the file) when it is not there or not readable."""
    path = state_path(checkpoint_dir, name)
    if not path.is_file():
        raise CheckpointMissing(f"no trainer state {path}: the run has no {name!r} checkpoint")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointDamaged(f"checkpoint state {path} is damaged ({type(e).__name__}: "
                                f"{str(e)[:120]})") from None
    return parse_state(data, path)


def save_agent(agent: Any, checkpoint_dir: Path, name: str, include_replay: bool) -> Path:
    """``agent.save`` into a temporary file, then an atomic rename over ``<name>.pt``."""
    path = agent_path(checkpoint_dir, name)
    tmp = path.with_name(f".{name}.tmp.pt")
    agent.save(tmp, include_replay=include_replay)
    os.replace(tmp, path)
    return path


def write_checkpoint(checkpoint_dir: Path, name: str, agent: Any, state: TrainerState, *,
                     include_replay: bool, keep_previous: bool = False) -> Path:
    """Write checkpoint ``name`` (agent + state) as one unit; with ``keep_previous`` the
    pair it replaces becomes ``previous``. Returns the agent file."""
    folder = Path(checkpoint_dir)
    folder.mkdir(parents=True, exist_ok=True)
    pt, js = agent_path(folder, name), state_path(folder, name)
    tmp_pt, tmp_js = folder / f".{name}.pt.tmp", folder / f".{name}.state.json.tmp"
    meta = {"run_uid": state.run_uid, "config_hash": state.config_hash,
            "episode": state.episode, "global_step": state.global_step, "name": name,
            "speed_limit_kmh": state.speed_limit_kmh}
    try:
        agent.save(tmp_pt, include_replay=include_replay, meta=meta)
    except TypeError:  # an agent whose save takes no meta (stand-ins)
        agent.save(tmp_pt, include_replay=include_replay)
    _fsync_file(tmp_pt)
    state.format = STATE_FORMAT
    state.agent_file = pt.name
    state.agent_bytes = tmp_pt.stat().st_size
    state.agent_sha256 = sha256_file(tmp_pt)
    _write_json(tmp_js, asdict(state))
    if keep_previous and pt.is_file() and js.is_file():
        os.replace(pt, agent_path(folder, PREVIOUS))
        os.replace(js, state_path(folder, PREVIOUS))
    os.replace(tmp_pt, pt)
    os.replace(tmp_js, js)
    _fsync_dir(folder)
    return pt


def check_identity(state: TrainerState, where: Path, *, run_uid: str | None,
                   config_hash: str | None, run_name: str | None = None) -> None:
    """``CheckpointMismatch`` when ``state`` is another run's (uid) or another config's."""
    who = run_name or "this run"
    if run_uid and state.run_uid and state.run_uid != run_uid:
        raise CheckpointMismatch(
            f"checkpoint {where} belongs to another run (run id {state.run_uid[:12]}, "
            f"{who} is {run_uid[:12]}): refusing to use it. Was the folder copied, or is "
            "it another database's?")
    if config_hash and state.config_hash and state.config_hash != config_hash:
        raise CheckpointMismatch(
            f"checkpoint {where} was written with config {state.config_hash[:12]}, "
            f"{who}'s config is {config_hash[:12]}: refusing to use it")


def verify_agent_file(state: TrainerState, pt: Path) -> None:
    """``CheckpointMissing`` / ``CheckpointDamaged`` unless ``pt`` is the agent file that
    ``state`` was written with (size and SHA-256; states before format 2 carry none)."""
    if not pt.is_file():
        raise CheckpointMissing(f"checkpoint {pt} does not exist")
    if not state.agent_sha256:
        return
    size = pt.stat().st_size
    if size != state.agent_bytes:
        what = "truncated" if size < state.agent_bytes else "longer than written"
        raise CheckpointDamaged(f"checkpoint {pt} is damaged: {size} bytes, {state.agent_bytes} "
                                f"were written ({what})")
    if sha256_file(pt) != state.agent_sha256:
        raise CheckpointDamaged(f"checkpoint {pt} is damaged: its contents differ from what "
                                "was written (SHA-256 mismatch)")


def read_checkpoint(checkpoint_dir: Path, name: str, *, run_uid: str | None = None,
                    config_hash: str | None = None, run_name: str | None = None,
                    loader: Any = None, device: str = "cpu") -> tuple[Any, TrainerState]:
    """Checkpoint ``name`` of ``checkpoint_dir``, checked (identity, digest) and loaded:
    ``(agent, state)``. ``loader(path, device)`` loads the agent file."""
    state = load_state(checkpoint_dir, name)
    pt = agent_path(checkpoint_dir, name)
    check_identity(state, state_path(checkpoint_dir, name), run_uid=run_uid,
                   config_hash=config_hash, run_name=run_name)
    verify_agent_file(state, pt)
    return _load(pt, loader, device), state


def _load(pt: Path, loader: Any, device: str) -> Any:
    if loader is None:
        from torcs_lab.agent import DDPGAgent

        loader = DDPGAgent.load
    from torcs_lab.agent.files import AgentFileError

    try:
        return loader(pt, device)
    except AgentFileError as e:
        raise CheckpointDamaged(str(e)) from None


def load_agent_checked(path: Path, *, run_uid: str | None = None,
                       config_hash: str | None = None, run_name: str | None = None,
                       loader: Any = None, device: str = "cpu") -> Any:
    """An agent file (``latest.pt``, ``best.pt``, ``previous.pt`` or any path) checked
    against the run before use: the state file beside it (if any: identity, size,
    SHA-256) and the identity recorded inside the agent file. For ``evaluate``."""
    path = Path(path)
    js = _state_for(path)
    if js.is_file():
        state = load_state(path.parent, path.stem)
        check_identity(state, js, run_uid=run_uid, config_hash=config_hash, run_name=run_name)
        verify_agent_file(state, path)
    elif not path.is_file():
        raise CheckpointMissing(f"checkpoint {path} does not exist")
    agent = _load(path, loader, device)
    meta = getattr(agent, "meta", None) or {}
    inner = TrainerState(run_uid=str(meta.get("run_uid") or ""),
                         config_hash=str(meta.get("config_hash") or ""))
    check_identity(inner, path, run_uid=run_uid, config_hash=config_hash, run_name=run_name)
    return agent


def trained_speed_limit(config: RunConfig, meta: dict[str, Any] | None) -> float | None:
    """The speed limit (``config.speed_limit_kmh``) that a checkpoint's agent was last
    trained under, from the ``meta`` that ``write_checkpoint`` stored in the agent file
    (``agent.meta``): the evaluations and the agent files of a checkpoint drive with it.
    None when the run has no limit."""
    if config.speed_limit_kmh is None:
        return None
    meta = meta or {}
    if meta.get("speed_limit_kmh") is not None:
        return float(meta["speed_limit_kmh"])
    if meta.get("episode") is not None and meta.get("global_step") is not None:
        # no limit recorded (written before any episode ran): the one in force at its step
        return config.speed_limit_at(int(meta["episode"]), int(meta["global_step"]))
    # not written by the trainer (no step known): the schedule's value at the run's end
    return config.final_speed_limit()


def damaged_hint(path: Path, which: str) -> str:
    """The way out after a damaged ``which`` checkpoint (for one-line messages)."""
    folder = path.parent
    others = [n for n in (BEST, EVAL_BEST, PREVIOUS, LATEST)
              if n != which and agent_path(folder, n).is_file()]
    if not others:
        return "no other checkpoint is left in the folder"
    return "use " + " or ".join(
        f"--checkpoint {n}" if n != PREVIOUS else f"--checkpoint {agent_path(folder, n)}"
        for n in others)


def resolve_checkpoint(checkpoint_dir: Path | None, which: str) -> Path:
    """``latest`` / ``best`` / ``previous`` / ``eval-best`` in ``checkpoint_dir``, or a path
    to an agent file."""
    if which in NAMED:
        if checkpoint_dir is None:
            raise CheckpointMissing(f"checkpoint {which!r} needs the run's checkpoint folder")
        path = agent_path(checkpoint_dir, which)
        if not path.is_file():
            have = sorted(p.name for p in Path(checkpoint_dir).glob("*.pt")) \
                if Path(checkpoint_dir).is_dir() else []
            raise CheckpointMissing(
                f"no {which!r} checkpoint at {path} (found: {', '.join(have) or 'none'})")
        return path
    path = Path(which).expanduser()
    if not path.is_file():
        raise CheckpointMissing(
            f"checkpoint {which!r}: not {', '.join(repr(n) for n in NAMED)} or an existing "
            "file")
    return path
