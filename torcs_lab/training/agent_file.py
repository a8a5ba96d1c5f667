"""Agent files: a trained driver in one small file, and driving it on any track.

An agent file holds what driving needs and nothing of training: the actor's weights and
shape, and the observation settings it was trained with (sensor mask, range-finder
angles, control rate, car). A run's checkpoint (``latest.pt``/``best.pt``, with critic,
optimisers and often the replay buffer: tens of MB) is exported to one with
``export_agent``; ``drive_agent`` drives either kind on a track without a database. The
files are written with ``torch.save`` and read back with ``weights_only=True``: they hold
tensors, numbers and strings only.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from torcs_lab.common.config import RunConfig, Sensors

AGENT_FORMAT = "torcs-lab-agent"
AGENT_VERSION = 1


class AgentFileError(ValueError):
    """An agent file that cannot be read: the message names the file and why."""


@dataclass(frozen=True)
class AgentMeta:
    """Where an agent file's driver came from and how it observes."""

    sensors: dict[str, Any]
    control_hz: float
    car: str
    source: str  # e.g. "run12 (odd-vs-even/odd, seed 0) latest.pt at step 150000"
    config_hash: str
    pedals: str = "separate"  # files written before the one-pedal layout have none
    full_lock_kmh: float | None = None  # nor before the speed-dependent steering limit
    speed_limit_kmh: float | None = None  # nor before the speed limit (None: no limit)

    @classmethod
    def of_run(cls, config: RunConfig, source: str,
               speed_limit_kmh: float | None = None) -> AgentMeta:
        """``speed_limit_kmh``: the limit the checkpoint was trained under
        (``checkpoints.trained_speed_limit``); ignored for a run without one."""
        return cls(sensors=config.sensors.model_dump(mode="json"), control_hz=config.control_hz,
                   car=config.car, source=source, config_hash=config.config_hash(),
                   pedals=config.pedals, full_lock_kmh=config.full_lock_kmh,
                   speed_limit_kmh=None if config.speed_limit_kmh is None else speed_limit_kmh)

    def env(self, track: str) -> Any:
        """The simulator on ``track`` as this driver observes and acts."""
        from torcs_lab.torcs.env import TorcsEnv

        return TorcsEnv(track, control_hz=self.control_hz, pedals=self.pedals,
                        full_lock_kmh=self.full_lock_kmh, speed_limit_kmh=self.speed_limit_kmh,
                        angles=list(Sensors.model_validate(self.sensors).angles), car=self.car)


class Driver:
    """A deterministic policy: the actor of an agent file plus its observation builder."""

    def __init__(self, actor: Any, meta: AgentMeta) -> None:
        from torcs_lab.agent import ObservationBuilder

        self.actor = actor.eval()
        self.meta = meta
        self.builder = ObservationBuilder.from_schema(Sensors.model_validate(meta.sensors))

    def act(self, x: Any) -> Any:
        import numpy as np
        import torch

        with torch.no_grad():
            t = torch.as_tensor(np.asarray(x, dtype=np.float32)).reshape(1, -1)
            return self.actor(t)[0].numpy()


def _actor_spec(agent: Any) -> dict[str, Any]:
    cfg = agent.config
    return {"obs_dim": agent.obs_dim, "kinds": list(agent.output_activations),
            "low": agent.action_low.tolist(), "high": agent.action_high.tolist(),
            "hidden": list(cfg.actor_hidden), "activation": cfg.activation, "norm": cfg.norm,
            "final_init": cfg.final_init}


def export_agent(checkpoint: Path, config: RunConfig, out: Path, source: str) -> Path:
    """Write the agent file of ``checkpoint`` (a run's ``.pt``) trained with ``config``.
    With ``config.speed_limit_kmh`` the file drives under the limit the checkpoint was last
    trained under (recorded in it by the trainer; see ``checkpoints.trained_speed_limit``)."""
    from torcs_lab.agent import DDPGAgent
    from torcs_lab.training.checkpoints import trained_speed_limit

    agent = DDPGAgent.load(checkpoint, "cpu")
    return write_agent_file(agent, config, out, source,
                            trained_speed_limit(config, agent.meta))


def write_agent_file(agent: Any, config: RunConfig, out: Path, source: str,
                     speed_limit_kmh: float | None = None) -> Path:
    """Write the agent file of ``agent`` (a ``DDPGAgent`` in memory: its evaluated policy)
    trained with ``config``; ``speed_limit_kmh``: the limit it drives under."""
    import torch

    meta = AgentMeta.of_run(config, source, speed_limit_kmh)
    state = {"format": AGENT_FORMAT, "version": AGENT_VERSION,
             "actor_spec": json.dumps(_actor_spec(agent)), "meta": json.dumps(asdict(meta)),
             "actor": {k: v.detach().to("cpu").clone()
                       for k, v in agent.policy.state_dict().items()}}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, out)
    return out


def load_driver(path: Path, config: RunConfig | None = None) -> Driver:
    """The driver in ``path``: an agent file, or a run checkpoint together with the run's
    ``config`` (which says how it observes)."""
    import torch

    from torcs_lab.agent import DDPGAgent
    from torcs_lab.agent.networks import Actor

    path = Path(path)
    if not path.is_file():
        raise AgentFileError(f"agent file {path}: no such file")
    try:
        st = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise AgentFileError(f"agent file {path}: not readable ({type(e).__name__}); "
                             "is it a torcs-lab agent file or checkpoint?") from None
    if not isinstance(st, dict):
        raise AgentFileError(f"agent file {path}: not a torcs-lab agent file")
    if st.get("format") == AGENT_FORMAT:
        if st.get("version") != AGENT_VERSION:
            raise AgentFileError(f"agent file {path}: version {st.get('version')!r}; this "
                                 f"torcs-lab reads version {AGENT_VERSION}")
        spec, meta = json.loads(st["actor_spec"]), AgentMeta(**json.loads(st["meta"]))
        weights = st["actor"]
    elif "actor" in st and "obs_dim" in st:  # a run checkpoint (DDPGAgent.save)
        if config is None:
            raise AgentFileError(f"{path} is a run checkpoint: it does not say how the agent "
                                 "observes; drive it with --run, or export it first "
                                 "(torcs-lab export-agent)")
        cfg = st["config"]
        spec = {"obs_dim": st["obs_dim"], "kinds": st["output_activations"],
                "low": st["action_low"], "high": st["action_high"],
                "hidden": cfg["actor_hidden"], "activation": cfg["activation"],
                "norm": cfg["norm"], "final_init": cfg["final_init"]}
        from torcs_lab.training.checkpoints import trained_speed_limit

        meta = AgentMeta.of_run(config, str(path),
                                trained_speed_limit(config, st.get("meta") or {}))
        weights = DDPGAgent.policy_state(st)
    else:
        raise AgentFileError(f"agent file {path}: not a torcs-lab agent file")
    actor = Actor(spec["obs_dim"], spec["kinds"], spec["low"], spec["high"], spec["hidden"],
                  spec["activation"], spec["norm"], spec["final_init"])
    actor.load_state_dict(weights)
    driver = Driver(actor, meta)
    if driver.builder.dim != spec["obs_dim"]:
        raise AgentFileError(f"agent file {path}: the actor takes {spec['obs_dim']} inputs but "
                             f"its sensors give {driver.builder.dim}")
    return driver


@dataclass(frozen=True)
class DriveReport:
    """What ``torcs-lab drive --json`` prints."""

    track: str
    laps: int  # completed without leaving the road
    lap_times_s: list[float]
    distance_m: float  # before first leaving the road
    end: str
    builtin_best_lap_s: float | None
    builtin_driver: str | None
    builtin_ratio: float | None  # best lap / best built-in lap (same car)
    agent: str


def drive_agent(driver: Driver, track: str, laps: int = 1, *,
                builtin: tuple[str, float] | None = None) -> DriveReport:
    """Drive ``driver`` on ``track`` for ``laps`` laps (or until it leaves the road, turns
    around or stalls). ``builtin``: (driver, best lap s) of the yardstick robot."""
    from torcs_lab.training.evaluate import drive

    meta = driver.meta
    env = meta.env(track)
    try:
        r = drive(env, driver.act, driver.builder, track, laps, control_hz=meta.control_hz)
    finally:
        env.close()
    rec = r.record
    best = rec.best_lap_s
    ratio = best / builtin[1] if best is not None and builtin and builtin[1] > 0 else None
    return DriveReport(track=track, laps=rec.laps, lap_times_s=list(rec.lap_times_s),
                       distance_m=rec.distance_before_offroad_m, end=r.end,
                       builtin_best_lap_s=builtin[1] if builtin else None,
                       builtin_driver=builtin[0] if builtin else None,
                       builtin_ratio=ratio, agent=meta.source)
