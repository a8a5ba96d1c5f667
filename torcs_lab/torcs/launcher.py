"""Launch one headless torcs-bin race that drives the torcslab robot.

Each :class:`TorcsProcess` owns a private LOCALDIR (so parallel instances never
share files) and starts torcs-bin in its own process group. The robot is told
its UDP port, control period and timeout through environment variables, and
kills itself when the launching Python process dies (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

from torcs_lab.paths import cache_dir
from torcs_lab.torcs import install, tracks
from torcs_lab.torcs.errors import TorcsNotInstalled
from torcs_lab.torcs.scr import spin_us

RACE_NAME = "torcslab"
DEFAULT_LAPS = 1000
"""Far more laps than any episode drives: the env, not the race engine, ends episodes."""
EXIT_BIND_FAILED = 3
EXIT_NO_CLIENT = 4
EXIT_ACTION_TIMEOUT = 5
"""torcs-bin exit statuses set by the robot: port taken, no handshake, no action in time."""
MAX_DAMAGE = 1_000_000
"""The race engine removes a car past this damage; the default (10,000) ends episodes early."""


@dataclass(frozen=True)
class RaceSpec:
    """One race: the track, the robot's settings and the race rules."""

    track: str = "g-track-1"
    car: str = install.DEFAULT_CAR
    port: int = 3001
    repeat: int = 1  # robot ticks per control step
    timeout_ms: int = 10_000  # the robot's wait for an action; 0 = forever
    connect_ms: int = 10_000  # the robot's wait for the handshake; 0 = forever
    laps: int = DEFAULT_LAPS
    max_damage: int = MAX_DAMAGE
    fuel: float | None = None  # litres at the start; None = full tank
    client_port: int = 0  # the robot only listens to 127.0.0.1:client_port; 0 = anyone


def race_xml(spec: RaceSpec) -> str:
    """The race file: one torcslab driver (index 0) on ``spec.track``."""
    info = tracks.find_track(spec.track)  # UnknownTrackError lists the valid names
    return race_file_xml(info.name, info.category, install.MODULE, 0, spec.laps,
                         name=RACE_NAME, description="torcs-lab episode",
                         max_damage=spec.max_damage)


def race_file_xml(track: str, category: str, module: str, idx: int, laps: int, *,
                  name: str, description: str, max_damage: int | None = None,
                  extra_drivers: tuple[tuple[str, int], ...] = ()) -> str:
    """A console-mode race file for one driver (robot ``module``, driver ``idx``).

    ``max_damage`` None keeps the race engine's default damage limit. ``extra_drivers``:
    ``(module, idx)`` of further drivers, on the grid behind the first (in single file:
    the first driver's grid slot is the same as alone), e.g. the torcslab recorder.
    """
    damage = ("" if max_damage is None else
              f'\n    <attnum name="maximum dammage" val="{int(max_damage)}"/>')
    drivers = [(module, idx), *extra_drivers]
    entries = "\n".join(f"""    <section name="{i}">
      <attnum name="idx" val="{d_idx}"/>
      <attstr name="module" val="{d_mod}"/>
    </section>""" for i, (d_mod, d_idx) in enumerate(drivers, start=1))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="{name}" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="{name}"/>
    <attstr name="description" val="{description}"/>
    <attnum name="priority" val="10"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val="{track}"/>
      <attstr name="category" val="{category}"/>
    </section>
  </section>
  <section name="Races">
    <section name="1">
      <attstr name="name" val="Race"/>
    </section>
  </section>
  <section name="Race">
    <attnum name="distance" val="0"/>
    <attnum name="laps" val="{int(laps)}"/>
    <attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="no"/>{damage}
    <attstr name="display mode" val="results only"/>
    <attstr name="display results" val="no"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="25"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="10"/>
      <attnum name="initial speed" val="0"/>
      <attnum name="initial height" val="0.2"/>
    </section>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="{len(drivers)}"/>
    <attstr name="focused module" val="{module}"/>
    <attnum name="focused idx" val="{idx}"/>
{entries}
  </section>
</params>
"""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def instances_root() -> Path:
    return cache_dir() / "instances"


def outline_dir() -> Path:
    """Where the robot writes each track's outline, once per track (``<track>.json``)."""
    return cache_dir() / "tracks"


# Every live process, so that interpreter exit kills what close() did not.
_LIVE: weakref.WeakSet[TorcsProcess] = weakref.WeakSet()


def _kill_all() -> None:
    for p in list(_LIVE):
        p.kill()


atexit.register(_kill_all)


class TorcsProcess:
    """A private LOCALDIR plus at most one running torcs-bin race at a time."""

    def __init__(
        self, overlay: install.Overlay | None = None, torcs: install.TorcsInstall | None = None
    ):
        self.torcs = torcs or install.find_torcs()
        self.overlay = overlay or install.ensure_overlay()
        root = instances_root()
        root.mkdir(parents=True, exist_ok=True)
        self._reap_stale(root)
        self.local_dir = Path(tempfile.mkdtemp(prefix=f"{os.getpid()}-", dir=root))
        install.populate_local_dir(self.local_dir, self.torcs.data_dir)
        self._car: str | None = None
        self._box: list[subprocess.Popen | None] = [None]  # shared with the finalizer
        self.log_path = self.local_dir / "torcs.log"
        self._log = None
        self.spec: RaceSpec | None = None
        _LIVE.add(self)
        self._finalizer = weakref.finalize(self, _cleanup, self._box, self.local_dir)

    @property
    def proc(self) -> subprocess.Popen | None:
        return self._box[0]

    @proc.setter
    def proc(self, p: subprocess.Popen | None) -> None:
        self._box[0] = p

    @staticmethod
    def _reap_stale(root: Path) -> None:
        """Remove instance folders whose owning process is gone."""
        for d in root.iterdir():
            pid_s = d.name.split("-", 1)[0]
            if not pid_s.isdigit():
                continue
            try:
                os.kill(int(pid_s), 0)
            except ProcessLookupError:
                shutil.rmtree(d, ignore_errors=True)
            except PermissionError:
                pass

    def _write_robot_xml(self, car: str) -> None:
        if car == self._car:
            return
        if not (self.torcs.data_dir / "cars" / car).is_dir():
            cars = sorted(p.name for p in (self.torcs.data_dir / "cars").iterdir() if p.is_dir())
            raise ValueError(f"unknown car {car!r}; installed cars: {', '.join(cars)}")
        # TORCS reads LOCALDIR/drivers/<module>/<module>.xml before the data folder's copy.
        path = self.local_dir / "drivers" / install.MODULE / f"{install.MODULE}.xml"
        path.write_text(install.robot_xml(car))
        self._car = car

    def start(self, spec: RaceSpec) -> None:
        """Kill any running race and launch a new one (returns once the process exists)."""
        self.kill()
        self._write_robot_xml(spec.car)
        race = self.local_dir / f"{RACE_NAME}.xml"
        race.write_text(race_xml(spec))
        results = self.local_dir / "results" / RACE_NAME
        if results.is_dir():  # one file per race; do not let them pile up
            shutil.rmtree(results, ignore_errors=True)
        env = dict(os.environ)
        lib = str(self.torcs.lib_dir / "lib")
        env["LD_LIBRARY_PATH"] = lib + (
            ":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else ""
        )
        env["TORCS_LAB_SCR_PORT"] = str(spec.port)
        env["TORCS_LAB_SCR_REPEAT"] = str(spec.repeat)
        env["TORCS_LAB_SCR_TIMEOUT_MS"] = str(spec.timeout_ms)
        env["TORCS_LAB_SCR_CONNECT_MS"] = str(spec.connect_ms)
        env["TORCS_LAB_SCR_CLIENT_PORT"] = str(spec.client_port)
        env["TORCS_LAB_PARENT_PID"] = str(os.getpid())
        env["TORCS_LAB_OUTLINE_DIR"] = str(outline_dir())
        env.pop("TORCS_LAB_RECORD", None)  # recorder mode is for built-in robots' races
        if "TORCS_LAB_SPIN_US" in env:
            env["TORCS_LAB_SCR_SPIN_US"] = str(spin_us())
        if spec.fuel is not None:
            env["TORCS_LAB_SCR_FUEL"] = str(spec.fuel)
        else:
            env.pop("TORCS_LAB_SCR_FUEL", None)
        if self._log is None:
            self._log = open(self.log_path, "ab")  # noqa: SIM115 - lives as long as self
        else:
            self._log.truncate(0)
        cmd = [
            str(self.torcs.binary),
            "-l",
            str(self.local_dir) + "/",
            "-L",
            str(self.overlay.lib_dir) + "/",
            "-D",
            str(self.overlay.data_dir) + "/",
            "-r",
            str(race),
        ]
        try:
            self.proc = subprocess.Popen(
                cmd,
                cwd=self.overlay.data_dir,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=self._log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                close_fds=True,
            )
        except OSError as e:
            raise TorcsNotInstalled(
                f"cannot start {self.torcs.binary}: {e}; run `make setup`"
            ) from e
        self.spec = spec

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def log_tail(self, n: int = 15) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def kill(self) -> None:
        """Kill the race's whole process group and reap it."""
        p = self.proc
        self.proc = None
        _kill(p)

    def close(self) -> None:
        self.kill()
        if self._log is not None:
            self._log.close()
            self._log = None
        _LIVE.discard(self)
        self._finalizer()


def _kill(p: subprocess.Popen | None) -> None:
    if p is None:
        return
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)  # the whole group: nothing of it survives
    try:
        p.wait(timeout=5)
    except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL does not time out
        p.kill()
        p.wait(timeout=5)


def _cleanup(box: list[subprocess.Popen | None], local_dir: Path) -> None:
    _kill(box[0])
    box[0] = None
    shutil.rmtree(local_dir, ignore_errors=True)
