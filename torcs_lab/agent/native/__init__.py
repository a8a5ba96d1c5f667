"""The native DDPG update: ``_ddpgnative``, a torch C++ extension (``ddpg_update.cpp``).

``make native`` (part of ``make setup``) builds it for the venv's torch into
``$TORCS_LAB_CACHE/agent`` with a build stamp (torch version, sources' sha256).
:func:`load` returns the module, or None when it is not built, was built for another torch
or from other sources, fails to load, or ``TORCS_LAB_NATIVE=0`` is set; :func:`status` says
which. Without it the agent uses the pure-Python fused update (``fast_update``): same maths,
slower.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sysconfig
from pathlib import Path
from types import ModuleType

from torcs_lab.paths import cache_dir

NAME = "_ddpgnative"
SOURCE = Path(__file__).with_name("ddpg_update.cpp")
ACTIVATION_CODES = {"relu": 0, "tanh": 1, "elu": 2, "selu": 3}  # the C++ enum Act
ABI_VERSION = 1  # the module's ABI_VERSION this loader speaks

_loaded: tuple[ModuleType | None, str] | None = None


def build_dir() -> Path:
    """Where ``make native`` puts the module."""
    return cache_dir() / "agent"


def module_path() -> Path:
    return build_dir() / f"{NAME}{sysconfig.get_config_var('EXT_SUFFIX')}"


def _stamp() -> dict[str, str]:
    try:
        text = (build_dir() / f"{NAME}.build").read_text()
    except OSError:
        return {}
    return dict(line.split("=", 1) for line in text.splitlines() if "=" in line)


def _try_load() -> tuple[ModuleType | None, str]:
    if os.environ.get("TORCS_LAB_NATIVE", "1").strip().lower() in ("0", "no", "off", "false"):
        return None, "disabled by TORCS_LAB_NATIVE=0"
    path = module_path()
    if not path.is_file():
        return None, f"{path} not built (make native)"
    import torch

    stamp = _stamp()
    if stamp.get("torch") != torch.__version__:
        return None, (f"{path} was built for torch {stamp.get('torch', '?')}, this is "
                      f"{torch.__version__} (make native)")
    if stamp.get("sources") != hashlib.sha256(SOURCE.read_bytes()).hexdigest():
        return None, f"{path} is older than {SOURCE.name} (make native)"
    try:
        spec = importlib.util.spec_from_file_location(NAME, path)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    except (ImportError, OSError) as e:
        return None, f"{path} does not load: {str(e).splitlines()[0][:200]}"
    if getattr(mod, "ABI_VERSION", None) != ABI_VERSION:
        return None, f"{path} speaks ABI {getattr(mod, 'ABI_VERSION', '?')}, want {ABI_VERSION}"
    return mod, f"{path} (matrix products through {mod.gemm_backend()})"


def load() -> ModuleType | None:
    """The extension module, or None (see :func:`status` for why); loaded once."""
    global _loaded
    if _loaded is None:
        _loaded = _try_load()
    return _loaded[0]


def status() -> tuple[bool, str]:
    """(usable, what was found): the module's path and GEMM route, or why it is not used."""
    load()
    assert _loaded is not None
    return _loaded[0] is not None, _loaded[1]


def reset() -> None:
    """Forget the cached result (tests switch ``TORCS_LAB_NATIVE``)."""
    global _loaded
    _loaded = None
