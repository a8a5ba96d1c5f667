"""SCR championship protocol: message parsing/formatting and a UDP client.

Works against any SCR server (the championship's ``scr_server`` robot or our
lockstep ``torcslab`` robot). The server sends ``(name v1 v2 ...)`` groups, NUL
terminated; the client answers ``(accel a)(brake b)(gear g)(steer s)(clutch c)
(focus f)(meta m)``. Special datagrams: ``***identified***`` (handshake answer),
``***shutdown***`` (race over; our robot appends ``(reason R)`` after the NUL),
``***restart***`` and ``***timeout***`` (our robot: no action came in time).
"""

from __future__ import annotations

import ctypes
import importlib.util
import math
import os
import socket
import sysconfig
import time
from collections.abc import Callable, Sequence
from operator import itemgetter
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from torcs_lab.common.sensors import DEFAULT_ANGLES, N_RANGE_FINDERS, STATE_FIELDS, STATE_SIZES
from torcs_lab.torcs.errors import ProtocolError, TorcsCrashed, TorcsTimeout

N_VALUES = sum(STATE_SIZES.values())  # 79 numbers in a standard state message
POSE_GROUP = "pose"
"""The torcslab robot's extension of the state message, appended after the standard groups:
``(pose x y z yaw)``, the car's world position (m) and heading (rad). Parsers here keep
every group in the flat array and build observations from ``STATE_FIELDS`` only; any SCR
client that picks groups by name ignores it (``TORCS_LAB_SCR_POSE=0`` leaves it out)."""

IDENTIFIED = b"***identified***"
SHUTDOWN = b"***shutdown***"
RESTART = b"***restart***"
TIMEOUT = b"***timeout***"


def init_message(angles: Sequence[float] = DEFAULT_ANGLES, client_id: str = "SCR") -> bytes:
    """The handshake ``SCR(init a1 ... a19)`` with the range-finder angles in degrees."""
    if len(angles) != N_RANGE_FINDERS:
        raise ValueError(f"angles: need exactly 19 range-finder angles, got {len(angles)}")
    for i, a in enumerate(angles):
        if not math.isfinite(a) or not -180.0 <= a <= 180.0:
            raise ValueError(
                f"angles[{i}] = {a!r}: must be a finite number of degrees in [-180, 180]"
            )
    return f"{client_id}(init {' '.join(_fmt(a) for a in angles)})".encode()


def _fmt(v: float) -> str:
    return f"{v:.6f}".rstrip("0").rstrip(".") or "0"


def format_action(
    steer: float,
    accel: float,
    brake: float,
    gear: int = 1,
    clutch: float = 0.0,
    focus: int = 0,
    meta: int = 0,
) -> bytes:
    """The client's answer; values are sent as given (validate before)."""
    return b"(accel %.6f)(brake %.6f)(gear %d)(steer %.6f)(clutch %.6f)(focus %d)(meta %d)" % (
        accel,
        brake,
        gear,
        steer,
        clutch,
        focus,
        meta,
    )


def parse_action(data: bytes | str) -> dict[str, float]:
    """Parse an action message (what a server receives); missing fields take the defaults."""
    out = {
        "accel": 0.0,
        "brake": 0.0,
        "gear": 1.0,
        "steer": 0.0,
        "clutch": 0.0,
        "focus": 0.0,
        "meta": 0.0,
    }
    for name, vals in parse_groups(data).items():
        if vals:
            out[name] = vals[0]
    return out


def parse_groups(data: bytes | str) -> dict[str, list[float]]:
    """Generic parser: ``(name v ...)`` groups to ``{name: [floats]}`` (any order, any names)."""
    text = data.decode("ascii", "replace") if isinstance(data, bytes | bytearray) else data
    text = text.split("\0", 1)[0]
    out: dict[str, list[float]] = {}
    pos = 0
    while True:
        start = text.find("(", pos)
        if start < 0:
            break
        end = text.find(")", start)
        if end < 0:
            raise ProtocolError(f"unterminated group in SCR message: {text[start : start + 60]!r}")
        parts = text[start + 1 : end].split()
        pos = end + 1
        if not parts:
            continue
        try:
            out[parts[0]] = [float(x) for x in parts[1:]]
        except ValueError as e:
            raise ProtocolError(f"bad number in SCR group {parts[0]!r}: {e}") from None
    return out


def shutdown_reason(data: bytes) -> str:
    """The reason our robot appends to ``***shutdown***`` (``race_end`` when absent)."""
    _, _, tail = data.partition(b"\0")
    groups = tail.split(b"\0", 1)[0]
    if groups.startswith(b"(reason ") and groups.endswith(b")"):
        return groups[8:-1].decode("ascii", "replace")
    return "race_end"


# ------------------------------------------------------------------ fast state parsing


def _build_dir() -> Path:
    from torcs_lab.torcs.install import robot_build_dir  # late: avoids an import cycle

    return Path(robot_build_dir())


def _load_native() -> Callable | None:
    """``scr_parse`` from libscrparse.so (ctypes), built by ``make robot``."""
    path = _build_dir() / "libscrparse.so"
    if not path.is_file():
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    fn = lib.scr_parse
    # No argtypes: converting through them costs more than the parse itself; callers
    # pass (bytes, int, c_void_p, int, byref(c_uint)).
    fn.restype = ctypes.c_int
    return fn


def _load_fast() -> Any:
    """The ``_scrfast`` extension (built by ``make robot`` for the venv's Python), or None."""
    path = _build_dir() / f"_scrfast{sysconfig.get_config_var('EXT_SUFFIX')}"
    if not path.is_file():
        return None
    try:
        spec = importlib.util.spec_from_file_location("_scrfast", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    except (ImportError, OSError):
        return None
    return mod


def layout_hash(groups: Sequence[tuple[str, int]]) -> int:
    """FNV-1a over each group's name and value count: the native parsers' fingerprint."""
    h = 2166136261
    for name, count in groups:
        for c in name.encode():
            h = ((h ^ c) * 16777619) & 0xFFFFFFFF
        h = ((h ^ count) * 16777619) & 0xFFFFFFFF
    return h


class Accelerators(NamedTuple):
    """The compiled speed-ups that ``make robot`` builds (None where absent)."""

    fast: Any
    """The ``_scrfast`` extension module (``parse_obs``, ``format_action``)."""
    native: Callable | None
    """``scr_parse`` of ``libscrparse.so`` through ctypes."""


_LOADED: Accelerators | None = None


def accelerators() -> Accelerators:
    """The compiled speed-ups, loaded on first use; pure Python takes over without them."""
    global _LOADED
    if _LOADED is None:
        _LOADED = Accelerators(_load_fast(), _load_native())
    return _LOADED


def fast_action_formatter() -> Callable[[float, float, float, int, float, int, int], bytes]:
    """:func:`format_action` or its compiled twin (same bytes, about twice as fast).

    Called as ``fmt(steer, accel, brake, gear, clutch, focus, meta)``, all positional.
    """
    fast = accelerators().fast
    return fast.format_action if fast is not None else format_action


class StateParser:
    """Parses state messages into fresh float32 arrays, with the layout learnt once.

    The first message is parsed generically; it fixes the group order and sizes.
    Later messages go through the C extension ``_scrfast`` or the ctypes library
    ``libscrparse.so`` (both built by ``make robot``) when present, else through a
    pure-Python path; a message whose layout differs is parsed generically again.
    Observation dicts list the fields in ``STATE_FIELDS`` order (``torcs_lab.common.sensors``).

    ``on_layout(slices)`` (optional) is called with :meth:`slices` whenever a layout is
    learnt (the first message, or one whose groups differ): a caller that keeps indices
    into the flat array refreshes them there and pays nothing per message.
    """

    def __init__(
        self,
        use_native: bool = True,
        *,
        on_layout: Callable[[dict[str, slice]], None] | None = None,
    ):
        fast, native = accelerators() if use_native else (None, None)
        self.on_layout = on_layout
        self._fast = fast
        self._native = native
        self._layout: list[tuple[str, int, int]] | None = None  # (name, start, stop)
        self._fast_layout: tuple | None = None
        self._hash = ctypes.c_uint(0)
        self._expected_hash: int | None = None
        self._n = 0
        self._scratch = np.empty(256, dtype=np.float32)
        self._scratch_ptr = ctypes.c_void_p(self._scratch.ctypes.data)
        self._hash_ref = ctypes.byref(self._hash)
        self._views: Callable | None = None

    @property
    def native(self) -> bool:
        """True when a compiled parser is in use."""
        return self._fast is not None or self._native is not None

    @property
    def layout(self) -> tuple[tuple[str, int, int], ...] | None:
        """``(group, start, stop)`` of each group in server order; None before the first parse."""
        return None if self._layout is None else tuple(self._layout)

    def _learn(self, groups: dict[str, list[float]]) -> None:
        missing = [f for f in STATE_FIELDS if f not in groups]
        if missing:
            raise ProtocolError(f"SCR state message lacks {', '.join(missing)}")
        layout, pos = [], 0
        for name, vals in groups.items():
            layout.append((name, pos, pos + len(vals)))
            pos += len(vals)
        self._layout = layout
        self._n = pos
        self._expected_hash = layout_hash([(g, b - a) for g, a, b in layout])
        where = {g: (a, b) for g, a, b in layout}
        self._fast_layout = (
            pos,
            self._expected_hash,
            STATE_FIELDS,
            tuple(where[f][0] for f in STATE_FIELDS),
            tuple(where[f][1] for f in STATE_FIELDS),
        )
        self._views = itemgetter(*(slice(*where[f]) for f in STATE_FIELDS))
        if self.on_layout is not None:
            self.on_layout(self.slices())

    def parse_obs(self, data: bytes) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(flat, obs): all values in server order, and {field: float32 view of flat}."""
        if self._fast is not None and self._fast_layout is not None:
            out = self._fast.parse_obs(data, self._fast_layout)
            if out is not None:
                return out
        flat = self.parse_flat(data)
        return flat, dict(zip(STATE_FIELDS, self._views(flat), strict=True))

    def parse(self, data: bytes) -> dict[str, np.ndarray]:
        """State message -> {SCR field: float32 array}; arrays are views of one new buffer."""
        return self.parse_obs(data)[1]

    def parse_flat(self, data: bytes) -> np.ndarray:
        """All numbers of the message in server order, as one new float32 array."""
        native = self._native
        if native is not None and self._expected_hash is not None:
            n = native(data, len(data), self._scratch_ptr, 256, self._hash_ref)
            if n == self._n and self._hash.value == self._expected_hash:
                return self._scratch[:n].copy()
        groups = parse_groups(data)
        if (
            self._layout is None
            or [g for g, _, _ in self._layout] != list(groups)
            or any(len(groups[g]) != b - a for g, a, b in self._layout)
        ):
            self._learn(groups)
        flat = np.empty(self._n, dtype=np.float32)
        for name, a, b in self._layout:
            flat[a:b] = groups[name]
        return flat

    def slices(self) -> dict[str, slice]:
        """Where each field lies in :meth:`parse_flat`'s array (after the first parse)."""
        if self._layout is None:
            raise ProtocolError("no state message parsed yet")
        return {name: slice(a, b) for name, a, b in self._layout}


# ------------------------------------------------------------------ client


def spin_us() -> int:
    """``$TORCS_LAB_SPIN_US``: how long client and robot busy-poll before blocking (0: never).

    Busy-polling trades CPU for latency: it helps when cores are free and hurts on a
    machine that is already busy.
    """
    try:
        return max(0, int(os.environ.get("TORCS_LAB_SPIN_US", "0")))
    except ValueError:
        return 0


class SCRClient:
    """A UDP client of one SCR server.

    ``identify()`` sends the handshake until the server answers; ``recv()`` returns
    the next datagram (state or special message); ``send()`` sends an action.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 3001,
        *,
        angles: Sequence[float] = DEFAULT_ANGLES,
        timeout_s: float = 10.0,
        client_id: str = "SCR",
    ):
        if not 0 < port < 65536:
            raise ValueError(f"port {port}: must be in 1..65535")
        if not timeout_s > 0:
            raise ValueError(f"timeout_s {timeout_s}: must be > 0")
        self.host, self.port = host, port
        self.timeout_s = timeout_s
        self.spin_s = spin_us() * 1e-6
        self._init = init_message(angles, client_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((host, port))
        self.local_port: int = self.sock.getsockname()[1]
        self.sock.settimeout(timeout_s)

    def identify(
        self,
        timeout_s: float | None = None,
        *,
        retry_s: float = 0.002,
        alive: Callable[[], bool] | None = None,
    ) -> None:
        """Send ``SCR(init ...)`` every ``retry_s`` until ``***identified***``.

        ``alive`` (optional) is polled between tries: when it returns False the server
        is gone and :class:`TorcsCrashed` is raised.
        """
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        sock = self.sock
        sock.settimeout(retry_s)
        try:
            while True:
                try:
                    sock.send(self._init)
                    data = sock.recv(16384)
                    if data.startswith(IDENTIFIED):
                        return
                except (TimeoutError, ConnectionRefusedError):
                    pass
                if alive is not None and not alive():
                    raise TorcsCrashed(
                        f"SCR server on {self.host}:{self.port} exited during the handshake"
                    )
                if time.monotonic() > deadline:
                    raise TorcsTimeout(
                        f"no SCR server identified us on {self.host}:{self.port} "
                        f"within {timeout_s or self.timeout_s:.1f} s"
                    )
        finally:
            sock.settimeout(self.timeout_s)

    def recv(self) -> bytes:
        """The next datagram; :class:`TorcsTimeout` after ``timeout_s`` of silence."""
        if self.spin_s > 0:
            # Busy-poll first: a blocked process takes tens of microseconds to wake
            # (more on VMs), longer than the simulator needs for one step.
            until = time.perf_counter() + self.spin_s
            recv, flags = self.sock.recv, socket.MSG_DONTWAIT
            while True:
                try:
                    return recv(16384, flags)
                except BlockingIOError:
                    if time.perf_counter() > until:
                        break
                except ConnectionRefusedError:
                    raise TorcsCrashed(
                        f"the SCR server on {self.host}:{self.port} is gone (connection refused)"
                    ) from None
        try:
            return self.sock.recv(16384)
        except TimeoutError:
            raise TorcsTimeout(
                f"no message from the SCR server on {self.host}:{self.port} "
                f"within {self.timeout_s:.1f} s"
            ) from None
        except ConnectionRefusedError:
            raise TorcsCrashed(
                f"the SCR server on {self.host}:{self.port} is gone (connection refused)"
            ) from None

    def send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            raise TorcsCrashed(
                f"the SCR server on {self.host}:{self.port} is gone (connection refused)"
            ) from None

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> SCRClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
