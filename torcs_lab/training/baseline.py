"""TORCS's own robots as a yardstick: their lap times in console mode.

A built-in robot module ``M`` (berniw, inferno, bt, olethros, ...) offers up to
ten drivers, each with its own car, in ``<data>/drivers/M/M.xml``. For a
requested car we pick the driver index that already drives it (every shipped
robot except damned and sparkle has an index in ``car1-trb1``, the agent's car);
otherwise the first index is put into the requested car through a private copy
of ``M.xml`` in the race's LOCALDIR, which TORCS reads before the data folder's
copy (``swap_car``; the robot then drives that car with the setup it ships for
its own car). The car actually driven is read back from the results file and
stored with the lap times.

Lap times: the race engine prints ``Sim Time: T [s], Leader Laps: N`` each time
the leader (here: the only car) completes a lap; consecutive differences are the
lap times (the first includes the standing start). They are checked against the
results file (``LOCALDIR/results/<race>/results-*.xml``: total time, best lap,
laps, car, penalty time: the total is the laps plus the penalties), whose best
lap is the one stored as ``best_lap_s`` (the log's fastest lap when the file has
none, as after penalties). The log prints 0.01 s, the results file 0.001 s.

Telemetry (``record=True``): the race gets a second driver, a torcslab car in recorder
mode (``torcs_lab.torcs.telemetry``), which records the robot's car every robot tick
(position, speed, commands, ...) and leaves the race before the green light; the robot's
race is otherwise the same (same grid slot, same lap times to the millisecond). That race
runs on the project's overlay folders (which hold the torcslab module).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torcs_lab.torcs.launcher import race_file_xml

RACE_NAME = "baseline"
NOT_ROBOTS = {"human", "torcslab"}
LAP_LINE = re.compile(r"Sim Time:\s*([0-9.]+)\s*\[s\],\s*Leader Laps:\s*(\d+)")


class BaselineError(RuntimeError):
    """A built-in robot's race did not give lap times (the message says why)."""


@dataclass(frozen=True)
class RobotDriver:
    """One driver entry of a built-in robot module."""

    module: str
    idx: int
    name: str
    car: str


@dataclass
class BaselineResult:
    """One built-in robot's race on one track."""

    driver: str  # module name
    idx: int
    track: str
    car: str  # the car it drove (from the results file)
    car_swapped: bool
    laps: int  # laps completed
    lap_times_s: list[float]
    best_lap_s: float | None
    total_s: float | None
    damage: float
    wall_s: float
    extra: dict[str, Any] = field(default_factory=dict)
    telemetry: Any = None  # the robot's drive (pandas, db.telemetry.COLUMNS) when recorded


def _install() -> Any:
    from torcs_lab.torcs import install

    return install.find_torcs()


def builtin_robots(torcs: Any = None) -> list[str]:
    """Robot modules installed with TORCS (a .so in lib/drivers and an XML in data/drivers)."""
    torcs = torcs or _install()
    found = []
    lib = torcs.lib_dir / "drivers"
    for d in sorted(lib.iterdir()) if lib.is_dir() else []:
        m = d.name
        if m in NOT_ROBOTS:
            continue
        if (d / f"{m}.so").is_file() and (torcs.data_dir / "drivers" / m / f"{m}.xml").is_file():
            found.append(m)
    return found


def robot_drivers(module: str, torcs: Any = None) -> list[RobotDriver]:
    """The driver entries (index, name, car) of robot ``module``."""
    torcs = torcs or _install()
    robots = builtin_robots(torcs)
    if module not in robots:
        raise ValueError(f"unknown built-in driver {module!r}; installed robots: "
                         f"{', '.join(robots)}")
    root = ET.parse(torcs.data_dir / "drivers" / module / f"{module}.xml").getroot()
    out = []
    for sec in root.iterfind("./section[@name='Robots']/section[@name='index']/section"):
        try:
            idx = int(sec.get("name", ""))
        except ValueError:
            continue
        attrs = {a.get("name"): a.get("val") for a in sec.iter("attstr")}
        out.append(RobotDriver(module, idx, attrs.get("name") or f"{module} {idx}",
                               attrs.get("car name") or ""))
    return sorted(out, key=lambda d: d.idx)


def choose_driver(module: str, car: str | None, torcs: Any = None,
                  swap_car: bool = True, idx: int | None = None) -> tuple[RobotDriver, bool]:
    """The driver index for ``car`` and whether its car must be swapped.

    ``car=None``: the module's first index (or ``idx``) in its own car. ``idx`` given
    with a ``car``: that index, swapped into ``car`` unless it already drives it.
    """
    drivers = robot_drivers(module, torcs)
    if not drivers:
        raise ValueError(f"robot {module!r} lists no drivers in its {module}.xml")
    if idx is not None:
        pick = [d for d in drivers if d.idx == idx]
        if not pick:
            raise ValueError(f"robot {module!r} has no driver index {idx}; its indices: "
                             f"{', '.join(str(d.idx) for d in drivers)}")
        if car is None or pick[0].car == car:
            return pick[0], False
        if not swap_car:
            raise ValueError(f"{module} index {idx} drives {pick[0].car!r}, not {car!r}")
        return pick[0], True
    if car is None:
        return drivers[0], False
    for d in drivers:
        if d.car == car:
            return d, False
    if not swap_car:
        cars = sorted({d.car for d in drivers})
        raise ValueError(f"robot {module!r} has no driver in car {car!r} (its cars: "
                         f"{', '.join(cars)}); allow the car swap or pick one of those")
    return drivers[0], True


def race_xml(track: str, category: str, module: str, idx: int, laps: int) -> str:
    """A console-mode race file: one built-in robot, ``laps`` laps from a standing start."""
    return race_file_xml(track, category, module, idx, laps, name=RACE_NAME,
                         description="torcs-lab built-in driver baseline")


def swapped_robot_xml(source: Path, idx: int, car: str) -> str:
    """``source`` (a robot's XML) with driver ``idx`` put into ``car``."""
    tree = ET.parse(source)
    sec = tree.getroot().find(f"./section[@name='Robots']/section[@name='index']"
                              f"/section[@name='{idx}']")
    if sec is None:
        raise ValueError(f"{source} has no driver index {idx}")
    for a in sec.iter("attstr"):
        if a.get("name") == "car name":
            a.set("val", car)
            break
    else:
        ET.SubElement(sec, "attstr", {"name": "car name", "val": car})
    body = ET.tostring(tree.getroot(), encoding="unicode")
    return f'<?xml version="1.0" encoding="UTF-8"?>\n{body}\n'


def parse_lap_log(text: str) -> list[float]:
    """Lap times from the race engine's ``Sim Time: T [s], Leader Laps: N`` lines."""
    marks: dict[int, float] = {}
    for m in LAP_LINE.finditer(text):
        marks.setdefault(int(m.group(2)), float(m.group(1)))
    times, prev = [], 0.0
    for n in sorted(marks):
        if n <= 0:
            continue
        times.append(marks[n] - prev)
        prev = marks[n]
    return times


def parse_results(path: Path, module: str | None = None) -> dict[str, Any]:
    """A driver's rank entry of a TORCS results file (laps, time, best lap, car, ...): the
    first one, or the first of robot ``module`` (a recorded race also ranks the recorder)."""
    root = ET.parse(path).getroot()
    for rank in root.iter("section"):
        if rank.get("name") != "Rank":
            continue
        for entry in rank.findall("section"):
            vals: dict[str, Any] = {}
            for a in entry:
                name, val = a.get("name"), a.get("val")
                if name is None or val is None:
                    continue
                vals[name] = float(val) if a.tag == "attnum" else val
            if module is None or vals.get("module") == module:
                return vals
        break
    raise BaselineError(f"{path}: no race ranking in the results file")


def run_baseline(module: str, track: str, laps: int = 2, car: str | None = "car1-trb1", *,
                 swap_car: bool = True, idx: int | None = None,
                 timeout_s: float | None = None,
                 keep_dir: Path | None = None, record: bool = False) -> BaselineResult:
    """Race built-in robot ``module`` alone on ``track`` for ``laps`` laps in console mode.

    ``car``: the car to drive (see ``choose_driver``; None = the robot's own car);
    ``idx``: a specific driver index of the module; ``keep_dir``: keep the race's
    LOCALDIR (race file, results) under this folder instead of deleting it.
    With ``car=None`` and no ``idx``, drivers whose car the race engine refuses
    ("Bad Car category", e.g. olethros 0 in a rally car) are skipped for the next.
    ``record``: also record the robot's drive (``result.telemetry``, see the module
    docstring).
    """
    if car is not None or idx is not None:
        return _race(module, track, laps, car, swap_car=swap_car, idx=idx,
                     timeout_s=timeout_s, keep_dir=keep_dir, record=record)
    err: BaselineError | None = None
    for d in robot_drivers(module):
        try:
            return _race(module, track, laps, None, idx=d.idx, timeout_s=timeout_s,
                         keep_dir=keep_dir, record=record)
        except BaselineError as e:
            if "Bad Car category" not in str(e):
                raise
            err = e
    assert err is not None
    raise err


def _race(module: str, track: str, laps: int, car: str | None, *, swap_car: bool = True,
          idx: int | None = None, timeout_s: float | None = None,
          keep_dir: Path | None = None, record: bool = False) -> BaselineResult:
    import time

    from torcs_lab.torcs import install, launcher
    from torcs_lab.torcs.tracks import find_track

    if laps < 1:
        raise ValueError(f"laps = {laps}: must be >= 1")
    torcs = install.find_torcs()
    info = find_track(track)  # UnknownTrackError lists the installed tracks
    driver, swapped = choose_driver(module, car, torcs, swap_car, idx)
    if car is not None and not (torcs.data_dir / "cars" / car).is_dir():
        cars = sorted(p.name for p in (torcs.data_dir / "cars").iterdir() if p.is_dir())
        raise ValueError(f"unknown car {car!r}; installed cars: {', '.join(cars)}")
    root = Path(tempfile.mkdtemp(prefix="baseline-", dir=keep_dir))
    local = root / "local"
    install.populate_local_dir(local, torcs.data_dir)
    if swapped and car is not None:
        d = local / "drivers" / module
        d.mkdir(parents=True, exist_ok=True)
        (d / f"{module}.xml").write_text(
            swapped_robot_xml(torcs.data_dir / "drivers" / module / f"{module}.xml",
                              driver.idx, car))
    race = root / f"{RACE_NAME}.xml"
    env = dict(os.environ)
    env.pop("TORCS_LAB_RECORD", None)
    lib_dir, data_dir = torcs.lib_dir, torcs.data_dir
    recording = root / "recording.bin"
    if record:
        # the recorder is a torcslab car: the race runs on the overlay that holds it
        overlay = install.ensure_overlay()  # TorcsNotInstalled: make robot
        lib_dir, data_dir = overlay.lib_dir, overlay.data_dir
        env["TORCS_LAB_RECORD"] = str(recording)
        env["TORCS_LAB_OUTLINE_DIR"] = str(launcher.outline_dir())
        env["TORCS_LAB_PARENT_PID"] = str(os.getpid())
        race.write_text(race_file_xml(info.name, info.category, module, driver.idx, laps,
                                      name=RACE_NAME,
                                      description="torcs-lab built-in driver baseline",
                                      extra_drivers=((install.MODULE, 0),)))
    else:
        race.write_text(race_xml(info.name, info.category, module, driver.idx, laps))
    lib = str(torcs.lib_dir / "lib")
    env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"]
                                    if env.get("LD_LIBRARY_PATH") else "")
    cmd = [str(torcs.binary), "-l", f"{local}/", "-L", f"{lib_dir}/",
           "-D", f"{data_dir}/", "-r", str(race)]
    # Simulated time runs ~100x faster than the wall clock; the cap only catches a hang.
    timeout_s = timeout_s if timeout_s is not None else 60.0 + 10.0 * laps
    t0 = time.monotonic()
    try:
        # cwd = data folder: robots open some of their files by relative path.
        proc = subprocess.run(cmd, cwd=data_dir, env=env, stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, errors="replace",
                              timeout=timeout_s)
    except subprocess.TimeoutExpired as e:
        raise BaselineError(f"{module} on {track}: torcs-bin did not finish in "
                            f"{timeout_s:.0f} s") from e
    wall = time.monotonic() - t0
    try:
        results = sorted((local / "results" / RACE_NAME).glob("results-*.xml"))
        log = proc.stdout + proc.stderr
        if not results:
            tail = "\n".join(log.strip().splitlines()[-8:])
            raise BaselineError(f"{module} (idx {driver.idx}) on {track}: no results file "
                                f"(torcs-bin exit {proc.returncode}); log tail:\n{tail}")
        res = parse_results(results[-1], module)
        lap_times = parse_lap_log(log)
        done = int(res.get("laps", len(lap_times)))
        lap_times = lap_times[:done]
        total = res.get("time")
        penalty = float(res.get("penaltytime", 0.0) or 0.0)
        best = res.get("best lap time")
        # 0 = TORCS kept no best lap (e.g. a penalised race): the log's fastest lap then
        best = float(best) if best else (min(lap_times) if lap_times else None)
        if lap_times and total and abs(sum(lap_times) + penalty - float(total)) > 0.05 * laps:
            raise BaselineError(f"{module} on {track}: lap log sums to {sum(lap_times):.2f} s "
                                f"(+{penalty:.2f} s penalties) but the results file says "
                                f"{float(total):.2f} s")
        telemetry = None
        if record:
            from torcs_lab.torcs.telemetry import read_recording

            try:
                telemetry = read_recording(recording).frame()
            except (OSError, ValueError) as e:
                raise BaselineError(f"{module} on {track}: the recorder left no telemetry "
                                    f"({e})") from None
        return BaselineResult(
            driver=module, idx=driver.idx, track=info.name,
            car=str(res.get("car") or (car if swapped else driver.car)),
            car_swapped=swapped, laps=done, lap_times_s=[round(t, 3) for t in lap_times],
            best_lap_s=best, total_s=float(total) if total else None,
            damage=float(res.get("dammages", 0.0)), wall_s=wall,
            extra={"top_speed_kmh": res.get("top speed"), "driver_name": res.get("name"),
                   "penalty_s": penalty},
            telemetry=telemetry)
    finally:
        if keep_dir is None:
            shutil.rmtree(root, ignore_errors=True)
