"""``RaceSupervisor``: the torcs-bin races behind one :class:`~torcs_lab.torcs.env.TorcsEnv`.

It owns everything of an episode that is not the gymnasium API:

- launching a race: a free UDP port, a :class:`~torcs_lab.torcs.launcher.RaceSpec`, a
  :class:`~torcs_lab.torcs.launcher.TorcsProcess`, the SCR handshake and the first
  state message; a port taken between choosing and binding is retried on another;
- pre-launching the next episode's race while the current one runs, and swapping
  that standby in at the next :meth:`RaceSupervisor.start` (see :data:`PRELAUNCH`);
- the external-server mode (``server="host:port"``): no process, a restart request
  (``meta=1``) ends the server's race and a new handshake joins the next one;
- diagnosis of a failed step: hung (nothing came in time), crashed (exit status and
  log tail), or the robot's own action timeout; and the special datagrams that end a
  race (shutdown, restart, timeout).

The env keeps the socket of :attr:`RaceSupervisor.client` for its hot path and calls
:meth:`RaceSupervisor.diagnose` / :meth:`RaceSupervisor.end_reason` only when a step
does not return a state message.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from dataclasses import dataclass
from typing import NoReturn

from torcs_lab.torcs import launcher, scr
from torcs_lab.torcs.errors import ProtocolError, TorcsCrashed, TorcsError, TorcsTimeout

__all__ = ["PRELAUNCH", "RaceSetup", "RaceSupervisor", "parse_server"]

PRELAUNCH = os.environ.get("TORCS_LAB_PRELAUNCH", "1") != "0"
"""Start each next episode's torcs-bin in the background while the current one runs, so
``reset()`` only swaps it in (~ms instead of ~20-50 ms). ``TORCS_LAB_PRELAUNCH=0`` turns
it off (then each env holds one torcs-bin instead of two)."""

LAUNCH_TRIES = 3
"""Launches of one race before giving up when its port was taken meanwhile."""


def parse_server(server: str) -> tuple[str, int]:
    """``"host:port"`` -> ``(host, port)``; ``ValueError`` naming the expected form."""
    host, sep, port_s = server.rpartition(":")
    if not sep or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ValueError(f"server {server!r}: expected 'host:port' with a port in 1..65535")
    return host, int(port_s)


@dataclass(frozen=True)
class RaceSetup:
    """What one episode's race is made of; a standby race is used only when it matches.

    With an external server only ``angles`` and ``timeout_s`` apply.
    """

    track: str
    car: str
    repeat: int  # robot ticks per control step
    timeout_s: float  # both sides' wait for the other (handshake, each step)
    laps: int
    angles: tuple[float, ...]


class RaceSupervisor:
    """Starts, swaps, diagnoses and ends the races of one env (one race at a time).

    Args:
        server: ``(host, port)`` of an SCR server started elsewhere; None launches
            torcs-bin races here.
        prelaunch: pre-launch the next race (default :data:`PRELAUNCH`).
    """

    def __init__(self, server: tuple[str, int] | None = None, *, prelaunch: bool | None = None):
        self.server = server
        self.prelaunch = PRELAUNCH if prelaunch is None else bool(prelaunch)
        self._setup: RaceSetup | None = None  # of the race started last
        self._proc: launcher.TorcsProcess | None = None  # runs the current race
        self._other: launcher.TorcsProcess | None = None  # runs the standby race
        self._standby: tuple[scr.SCRClient, RaceSetup] | None = None
        self._client: scr.SCRClient | None = None
        self._live = False  # the current race has sent its first state and not ended

    # ------------------------------------------------------------------ state

    @property
    def client(self) -> scr.SCRClient | None:
        """The SCR client of the current race (None when no race is on)."""
        return self._client

    @property
    def running(self) -> bool:
        """True from the first state message until the race ends or is ended."""
        return self._live

    @property
    def process(self) -> launcher.TorcsProcess | None:
        """The process of the current race (None with an external server)."""
        return self._proc

    @property
    def standby_process(self) -> launcher.TorcsProcess | None:
        """The process of the pre-launched next race, None when there is none."""
        return self._other if self._standby is not None else None

    # ------------------------------------------------------------------ races

    def start(self, setup: RaceSetup) -> bytes:
        """End the current race, start one for ``setup``; returns its first state message.

        Swaps the standby race in when it was pre-launched for the same setup; pre-launches
        the next race only while consecutive races share their setup (a trainer cycling
        tracks would otherwise pay for a useless start-up every episode).
        """
        if self.server is not None and self._live:
            # End the server's running race (SCR restart request); `torcs serve` then
            # starts the next one and we identify again.
            self._request_restart()
        self.end()
        repeat_setup = self._setup is None or setup == self._setup
        self._setup = setup
        if self.server is not None:
            host, port = self.server
            self._client = scr.SCRClient(
                host, port, angles=setup.angles, timeout_s=setup.timeout_s
            )
            self._client.identify()
            return self._first_state()
        standby, self._standby = self._standby, None
        if standby is not None:
            client, ssetup = standby
            if ssetup == setup and self._other is not None and self._other.alive():
                # The standby race has loaded while the last episode ran: swap it in.
                self._proc, self._other = self._other, self._proc
                self._client = client
                try:
                    client.identify(alive=self._proc.alive)
                    data = self._first_state()
                except TorcsError:
                    self.end()  # start afresh below
                else:
                    self._prelaunch(setup)
                    return data
            else:
                client.close()
                if self._other is not None:
                    self._other.kill()
        data = self._start_fresh(setup)
        if repeat_setup:
            self._prelaunch(setup)
        return data

    def end(self, kill: bool = True) -> None:
        """End the current race: close its client and (``kill``) kill its process."""
        self._live = False
        if self._client is not None:
            self._client.close()
            self._client = None
        if kill and self._proc is not None:
            self._proc.kill()

    def close(self) -> None:
        """End every race and free the instance folders; safe to call twice.

        With an external server its running race is ended (meta=1) instead.
        """
        if self.server is not None and self._live:
            self._request_restart()
        self.end()
        if self._standby is not None:
            self._standby[0].close()
            self._standby = None
        for proc in (self._proc, self._other):
            if proc is not None:
                proc.close()
        self._proc = self._other = None

    # ------------------------------------------------------------------ diagnosis

    def diagnose(self, error: BaseException) -> NoReturn:
        """A step's send/recv failed with ``error``: end the race and raise why.

        :class:`TorcsTimeout` for a hung race or the robot's action timeout,
        :class:`TorcsCrashed` (exit status, log tail) for a dead one; anything else is
        re-raised as it is, the race left alone.
        """
        if isinstance(error, TorcsTimeout | TimeoutError):
            self._hung()
        if isinstance(error, TorcsCrashed | ConnectionError):
            self._crashed()
        raise error

    def end_reason(self, data: bytes) -> str:
        """A special datagram (``*...``) came instead of a state: the race ended.

        Returns the termination reason (``race_end``, ``eliminated``, ..., ``restart``);
        raises :class:`TorcsTimeout` when the robot gave up waiting for an action, and
        :class:`ProtocolError` (the race left running) for anything else.
        """
        if data.startswith(scr.SHUTDOWN):
            self.end(kill=False)
            return scr.shutdown_reason(data)
        if data.startswith(scr.TIMEOUT):
            self.end()
            self._robot_timeout()
        if data.startswith(scr.RESTART):
            self.end(kill=False)
            return "restart"
        raise ProtocolError(f"unexpected message from the SCR server: {data[:80]!r}")

    # ------------------------------------------------------------------ internals

    def _timeout_s(self) -> float:
        return self._setup.timeout_s if self._setup is not None else 0.0

    def _request_restart(self) -> None:
        with contextlib.suppress(TorcsError):
            self._client.send(scr.format_action(0.0, 0.0, 0.0, 0, meta=1))

    def _hung(self) -> NoReturn:
        """Nothing came from TORCS in time: a crash if the process is gone, else a hang."""
        if self._proc is not None and not self._proc.alive():
            self._crashed()
        self.end()
        raise TorcsTimeout(
            f"TORCS sent nothing for {self._timeout_s():g} s (hung); the race was killed, "
            "call reset()"
        ) from None

    def _crashed(self) -> NoReturn:
        detail, rc = "", None
        if self._proc is not None:
            if self._proc.alive():  # connection refused but alive: give it a moment to exit
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self._proc.proc.wait(timeout=0.5)
            rc = self._proc.returncode()
            tail = self._proc.log_tail()
            detail = f" (exit status {rc}); log {self._proc.log_path}:\n{tail}"
        self.end()
        if rc == launcher.EXIT_ACTION_TIMEOUT:
            self._robot_timeout()
        raise TorcsCrashed(f"torcs-bin stopped in the middle of the episode{detail}")

    def _robot_timeout(self) -> NoReturn:
        raise TorcsTimeout(
            f"the robot waited more than timeout_s={self._timeout_s():g} s for an "
            "action and ended the race; call reset() (raise timeout_s if the "
            "agent needs longer between steps)"
        )

    def _recv(self) -> bytes:
        try:
            return self._client.recv()
        except TorcsCrashed:
            self._crashed()
        except TorcsTimeout:
            self._hung()

    def _first_state(self) -> bytes:
        data = self._recv()
        if data[:1] == b"*":
            raise ProtocolError(f"expected the first state message, got {data[:80]!r}")
        self._live = True
        return data

    def _launch(self, proc: launcher.TorcsProcess, setup: RaceSetup,
                connect_ms: int) -> scr.SCRClient:
        port = launcher.free_udp_port()
        client = scr.SCRClient("127.0.0.1", port, angles=setup.angles, timeout_s=setup.timeout_s)
        spec = launcher.RaceSpec(
            track=setup.track,
            car=setup.car,
            port=port,
            repeat=setup.repeat,
            timeout_ms=int(setup.timeout_s * 1000),
            connect_ms=connect_ms,
            laps=setup.laps,
            client_port=client.local_port,
        )
        try:
            proc.start(spec)
        except BaseException:
            client.close()
            raise
        return client

    def _prelaunch(self, setup: RaceSetup) -> None:
        """Start the next race now, so that the next start() finds it loaded."""
        if not self.prelaunch:
            return
        try:
            if self._other is None:
                self._other = launcher.TorcsProcess()
            # it waits for our handshake as long as it takes (it dies with us)
            self._standby = (self._launch(self._other, setup, connect_ms=0), setup)
        except (TorcsError, OSError, ValueError):
            self._standby = None

    def _start_fresh(self, setup: RaceSetup) -> bytes:
        if self._proc is None:
            self._proc = launcher.TorcsProcess()
        last_err: TorcsError | None = None
        for _attempt in range(LAUNCH_TRIES):  # a port taken meanwhile: try another
            self._client = self._launch(
                self._proc, setup, connect_ms=int(setup.timeout_s * 1000)
            )
            try:
                self._client.identify(alive=self._proc.alive)
                return self._first_state()
            except TorcsCrashed as e:
                tail = self._proc.log_tail()
                last_err = TorcsCrashed(f"{e}; log {self._proc.log_path}:\n{tail}")
                self.end()
                if "cannot bind" not in tail:
                    break
            except TorcsTimeout:
                self.end()
                raise
        assert last_err is not None
        raise last_err

