"""What machine a benchmark ran on (every `torcs-lab bench ...` prints it).

``machine_info()`` is the one ``"machine"`` section of every benchmark's JSON, with the
same keys everywhere: ``cpu``, ``cores``, ``python``, ``torch``, ``load_avg_1m``.
"""

from __future__ import annotations

import os
import platform
from importlib.metadata import PackageNotFoundError, version
from typing import Any


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def load_1m() -> float:
    """The 1-minute load average (NaN where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except (OSError, AttributeError):
        return float("nan")


def torch_version() -> str | None:
    """The installed torch's version, read from its metadata (torch is not imported)."""
    try:
        return version("torch")
    except PackageNotFoundError:
        return None


def machine_info() -> dict[str, Any]:
    """The machine section of a benchmark result; the load average is taken now."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch_version(),
        "load_avg_1m": round(load_1m(), 2),
    }
