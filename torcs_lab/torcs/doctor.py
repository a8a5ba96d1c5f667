"""``torcs-lab doctor``: is everything in place to train on real TORCS?

Each check says what it found and, when something is missing, the exact command
that fixes it.
"""

from __future__ import annotations

import hashlib
import importlib
import time
from dataclasses import dataclass
from pathlib import Path

from torcs_lab.torcs import install, tracks
from torcs_lab.torcs.errors import TorcsError, TorcsNotInstalled

PYTHON_DEPS = (
    "numpy",
    "gymnasium",
    "torch",
    "typer",
    "rich",
    "sqlalchemy",
    "alembic",
    "pandas",
    "plotnine",
    "pydantic",
    "pyarrow",
    "imageio",
    "imageio_ffmpeg",
)


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""  # the command that fixes it (empty when ok)
    required: bool = True  # a failed optional check only warns


def _stale_build(so: Path, sources: list[Path]) -> str | None:
    """Why the robot build ``so`` does not match its sources, or None when it does.

    The build stamp's ``source=<sha256>  <file>`` lines (written by the robot Makefile, one
    per source file and the Makefile itself) decide where present, since file times do not
    survive a copy of the tree; older builds are judged by the modification times of
    ``sources``.
    """
    stamp = so.parent / f"{install.MODULE}.build"
    lines = stamp.read_text().splitlines() if stamp.is_file() else []
    recorded = [ln.removeprefix("source=").split(None, 1) for ln in lines
                if ln.startswith("source=")]
    if recorded:
        robot = Path(__file__).parent / "robot"
        changed = [name for digest, name in recorded
                   if not (robot / name).is_file()
                   or hashlib.sha256((robot / name).read_bytes()).hexdigest() != digest]
        return f"was built from other versions of {', '.join(changed)}" if changed else None
    newer = [p.name for p in sources if p.stat().st_mtime > so.stat().st_mtime]
    return f"is older than {', '.join(newer)}" if newer else None


def run_checks(smoke: bool = True) -> list[Check]:
    """All checks, in dependency order; later ones still run when earlier ones fail."""
    out: list[Check] = []
    torcs = None
    try:
        torcs = install.find_torcs()
        out.append(Check("TORCS binary", True, str(torcs.binary)))
    except TorcsNotInstalled as e:
        out.append(Check("TORCS binary", False, str(e), "make setup"))

    names = tracks.track_names()
    if names:
        out.append(Check("TORCS data", True, f"{tracks.data_dir()}: {len(names)} tracks"))
    else:
        out.append(
            Check("TORCS data", False, f"no tracks under {tracks.data_dir()}/tracks", "make setup")
        )

    hdr = install.headers_dir()
    if (hdr / ".complete").is_file() and (hdr / "robot.h").is_file():
        src = (hdr / ".source").read_text().strip() if (hdr / ".source").is_file() else "?"
        out.append(Check("TORCS headers", True, f"{hdr} ({src})"))
    else:
        out.append(Check("TORCS headers", False, f"{hdr} missing or incomplete", "make headers"))

    so = install.robot_so()
    src = Path(__file__).parent / "robot"
    # in the robot Makefile's order ($(SRCS) $(HDRS)): the build stamp hashes them so
    sources = [
        p for p in (src / "torcslab.cpp", src / "geometry.cpp", src / "telemetry.cpp",
                    src / "geometry.h", src / "telemetry.h") if p.is_file()
    ]
    if so.is_file():
        stale = _stale_build(so, sources)
        if stale:
            out.append(Check("robot build", False, f"{so} {stale}", "make robot"))
        else:
            out.append(Check("robot build", True, str(so)))
    else:
        out.append(Check("robot build", False, f"{so} not built", "make robot"))

    if so.is_file():
        chk = install.check_robot(so, torcs)
        out.append(Check("robot ABI", chk.ok, chk.detail, "" if chk.ok else "make robot"))
    else:
        out.append(Check("robot ABI", False, "no robot to check", "make robot"))

    from torcs_lab.torcs import scr

    fast, native = scr.accelerators()
    have = [n for n, m in (("_scrfast", fast), ("libscrparse.so", native)) if m is not None]
    out.append(
        Check(
            "fast SCR parsing",
            len(have) == 2,
            f"{', '.join(have)} in {install.robot_build_dir()}"
            if have
            else "pure-Python parsing (slower)",
            "" if len(have) == 2 else "make robot",
            required=False,
        )
    )

    ov = install.overlay_ready()
    if ov is not None:
        out.append(Check("overlay", True, f"-L {ov.lib_dir} -D {ov.data_dir}"))
    else:
        out.append(
            Check(
                "overlay", False, f"{install.overlay_paths().root} missing or stale", "make robot"
            )
        )

    missing = []
    for mod in PYTHON_DEPS:
        try:
            importlib.import_module(mod)
        except Exception:  # noqa: BLE001 - any import failure means "not usable"
            missing.append(mod)
    if missing:
        out.append(Check("Python deps", False, f"cannot import {', '.join(missing)}", "make venv"))
    else:
        out.append(Check("Python deps", True, ", ".join(PYTHON_DEPS)))
    out.append(_postgres_driver())

    if smoke:
        if all(c.ok for c in out if c.required):
            out.append(_smoke())
        else:
            out.append(
                Check("TorcsEnv smoke test", False, "skipped: fix the problems above", "make setup")
            )
    return out


def _postgres_driver() -> Check:
    """psycopg 3, for postgresql:// results databases (optional: SQLite needs nothing)."""
    try:
        psycopg = importlib.import_module("psycopg")
        impl = getattr(getattr(psycopg, "pq", None), "__impl__", "?")
        return Check("PostgreSQL driver", True,
                     f"psycopg {getattr(psycopg, '__version__', '?')} ({impl})", required=False)
    except Exception as e:  # noqa: BLE001 - any import failure means "not usable"
        return Check("PostgreSQL driver", False,
                     f"psycopg not importable ({type(e).__name__}): postgresql:// --db URLs "
                     "will not work (SQLite is unaffected)",
                     "pip install -e '.[postgres]' (make setup does)", required=False)


def _smoke() -> Check:
    from torcs_lab.torcs.controllers import scripted_action
    from torcs_lab.torcs.env import TorcsEnv

    env = TorcsEnv("g-track-1", timeout_s=10.0)
    try:
        t0 = time.perf_counter()
        obs, _ = env.reset()
        reset_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        n = 200
        for _ in range(n):
            obs, *_ = env.step(scripted_action(obs))
        rate = n / (time.perf_counter() - t0)
        return Check(
            "TorcsEnv smoke test",
            True,
            f"reset {reset_ms:.0f} ms, {rate:,.0f} steps/s over {n} steps",
        )
    except TorcsError as e:
        return Check("TorcsEnv smoke test", False, str(e).splitlines()[0], "make setup")
    finally:
        env.close()
