"""Real autopilot SITLs (ArduCopter, PX4 SIH) as child processes, and a readiness check.

:class:`SitlProcess` starts ``start-arducopter`` or ``start-px4`` from the SITL folder
(:func:`sitl_dir`) on a free instance number N, in its own process group, with its console
(stdout and stderr) in :attr:`SitlProcess.console_log`, and always ends the whole group again
(:meth:`SitlProcess.stop`: SIGTERM, SIGKILL after 3 s; also from ``with``/``async with`` on any
exception or KeyboardInterrupt, and at interpreter exit). :attr:`SitlProcess.url` is the
pymavlink connection string the companion application uses; the readiness check
(:func:`wait_ready`) talks to the autopilot on a *different* link, so the application's link
is untouched and free when it is ready.

Ports (all on 127.0.0.1, N the instance):

- ArduCopter: TCP servers 5760+10N (SERIAL0, the application: ``tcp:127.0.0.1:5760+10N``),
  5762+10N (SERIAL1, the readiness check), 5763+10N (SERIAL2); UDP 5501+10N (SITL's RC input).
  The SITL simulates nothing, and opens SERIAL1/2 only, once a client has connected to SERIAL0:
  :meth:`SitlProcess.start` connects there once and closes again (``start_simulation``); SERIAL0
  takes the application's connection afterwards (measured: a new client on SERIAL0 after a
  closed one gets heartbeats at once).
- PX4: the onboard (offboard API) link listens on UDP 14580+N and sends to 14540+N (the
  application: ``udpin:127.0.0.1:14540+N``); the GCS link listens on 18570+N and, started with
  ``start-px4 -g``, sends to the port :attr:`SitlProcess.gcs_port` given here (19570+N): the
  readiness check listens there (``udpin:``), so the GCS link latches on to that port, never the
  onboard one. Also bound: 14280+N, 13030+N, 19450+N; a lock ``/tmp/px4_lock-N``. N is 0..9
  (the start script gives instances above 9 one shared remote port).

N is found by probing those ports with sockets, under a lock file per kind and N in
``<tmp>/uavdrop-sitl/`` that is held while the SITL runs, so that two processes of this project
never take the same N.

Readiness, as measured on these SITLs (ArduCopter V4.7.0-dev 2598e9d4, PX4 v1.17.0-dev 752ecd3d;
times from the start of the simulation):

- ArduCopter: a HEARTBEAT (MAV_STATE_BOOT, then STANDBY) at once; SYS_STATUS's
  MAV_SYS_STATUS_PREARM_CHECK health bit comes at ~20-30 s but arming in GUIDED needs a position
  estimate as well: EKF_STATUS_REPORT flags with attitude, horizontal/vertical velocity and
  absolute horizontal/vertical position set and neither ``EKF_UNINITIALIZED`` nor
  ``EKF_CONST_POS_MODE``; GPS_RAW_INT fix >= 3 and LOCAL_POSITION_NED arriving. Ready is all of
  those, held for :data:`READY_HOLD_S`; LOCAL_POSITION_NED appears only with the position
  estimate (~41 s), so it is the last to come. Ready at ~42 s; arming in GUIDED at once then
  succeeded (see :data:`MEASURED`).
- PX4: HEARTBEAT at once; the pre-arm bit of SYS_STATUS health, GPS fix >= 3 and
  LOCAL_POSITION_NED together; its "Ready for takeoff!" STATUSTEXT (sent only while it hears a
  GCS heartbeat on the link, which the check sends) is recorded but not required: it comes at
  ~10 s (the SITL README), while arming is accepted once the pre-arm bit is set (~4-6 s).

All times are seconds of ``time.monotonic()``; no frames are involved here.
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import fcntl
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, TextIO

SitlKind = Literal["ardupilot", "px4"]

START_SCRIPTS: dict[SitlKind, str] = {"ardupilot": "start-arducopter", "px4": "start-px4"}
ENV_VAR = "UAVDROP_SITL_DIR"

MAX_INSTANCE: dict[SitlKind, int] = {"ardupilot": 40, "px4": 9}
PX4_GCS_REMOTE_BASE = 19570
"""The GCS link of PX4 instance N sends to 19570+N (``start-px4 -g``), where the check listens."""

STOP_GRACE_S = 3.0
"""SIGTERM to SIGKILL, s."""
READY_HOLD_S = 1.0
"""All readiness conditions must hold this long, s (ArduCopter's EKF flags flicker at start)."""
STATUS_FRESH_S = 3.0
"""A status message (SYS_STATUS, EKF_STATUS_REPORT, ...) older than this is stale, s."""

MEASURED: dict[str, str] = {
    "ardupilot": (
        "from its first SERIAL0 client: HEARTBEAT 0.02-0.8 s (BOOT, STANDBY at 2.7 s, STABILIZE);"
        " GPS fix 3 at 9-10 s; 'EKF3 IMU0 origin set' 20 s; pre-arm bit 22.5-23.3 s; 'EKF3 IMU0"
        " is using GPS', EKF flags and the first LOCAL_POSITION_NED together at 40.8-41.6 s;"
        " ready 41.9-42.6 s; GUIDED then ARM accepted at the first attempt 1.5 s later"
    ),
    "px4": (
        "from the start: HEARTBEAT ~0.9 s (UNINIT, AUTO.LOITER); GPS fix and LOCAL_POSITION_NED"
        " at once; STANDBY and the pre-arm bit together at 2.9-5.2 s; ready 3.9-6.2 s; ARM in"
        " Hold accepted at the first attempt right then (5.8 s), before 'Ready for takeoff!'"
        " (~10 s per the SITL README)"
    ),
}
"""Readiness as measured on these SITLs (2 runs each, on a loaded 2-core machine)."""

# MAVLink constants (common.xml / ardupilotmega.xml), so that this module imports without them.
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_STANDBY = 3
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
EKF_ATTITUDE = 1
EKF_VELOCITY_HORIZ = 2
EKF_VELOCITY_VERT = 4
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_CONST_POS_MODE = 128
EKF_UNINITIALIZED = 1024
EKF_NEEDED = (
    EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_VELOCITY_VERT | EKF_POS_HORIZ_ABS | EKF_POS_VERT_ABS
)
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_LOCAL_POSITION_NED = 32
MSG_AUTOPILOT_VERSION = 148
MSG_EKF_STATUS_REPORT = 193
MSG_EXTENDED_SYS_STATE = 245


class SitlError(RuntimeError):
    """A SITL could not be started, died, or did not get ready in time."""


def repo_root() -> Path:
    """The folder holding the ``uavdrop`` package (the project root in a checkout)."""
    return Path(__file__).resolve().parent.parent.parent


def _valid_sitl_dir(path: Path) -> bool:
    return any((path / script).is_file() for script in START_SCRIPTS.values())


def sitl_dir(config_value: str | None = None) -> Path | None:
    """The SITL folder: ``$UAVDROP_SITL_DIR``, else ``config_value``, else the repo's sibling.

    The sibling is ``<repo>/../shared/sitl`` (repo: the folder holding the ``uavdrop`` package).

    The first of those that is set is the answer when it is a valid folder (one holding
    ``start-arducopter`` and/or ``start-px4``), None when it is not (a set but wrong value does not
    fall through to the next); None when none is set and the default does not exist either.
    """
    for value in (os.environ.get(ENV_VAR), config_value):
        if value:
            path = Path(value).expanduser().resolve()
            return path if _valid_sitl_dir(path) else None
    default = (repo_root().parent / "shared" / "sitl").resolve()
    return default if _valid_sitl_dir(default) else None


# --- ports and instances ----------------------------------------------------------------------


def tcp_port_free(port: int) -> bool:
    """Whether nothing listens on TCP ``port`` (bound as the SITLs do: all addresses)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT does not count
        try:
            s.bind(("0.0.0.0", port))  # noqa: S104 - a probe, closed at once
        except OSError:
            return False
    return True


def udp_port_free(port: int) -> bool:
    """Whether no socket is bound to UDP ``port`` (on any address)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))  # noqa: S104 - a probe, closed at once
        except OSError:
            return False
    return True


def instance_ports(kind: SitlKind, instance: int) -> tuple[list[int], list[int]]:
    """The (TCP, UDP) ports SITL ``kind`` binds as instance ``instance``."""
    n = instance
    if kind == "ardupilot":
        return [5760 + 10 * n, 5762 + 10 * n, 5763 + 10 * n], [5501 + 10 * n]
    udp = [14540 + n, 14580 + n, 18570 + n, 14280 + n, 13030 + n, 19450 + n]
    return [], [*udp, PX4_GCS_REMOTE_BASE + n]


def _px4_server_running(instance: int) -> bool:
    """Whether a PX4 server holds ``/tmp/px4_lock-N`` (a second one would become its client)."""
    path = Path(f"/tmp/px4_lock-{instance}")  # noqa: S108 - PX4's own fixed path
    if not path.exists():
        return False
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # closing releases a lock taken here
    return False


def instance_free(kind: SitlKind, instance: int) -> bool:
    """Whether all of instance ``instance``'s ports are free (and, for PX4, no server runs)."""
    tcp, udp = instance_ports(kind, instance)
    if kind == "px4" and _px4_server_running(instance):
        return False
    return all(tcp_port_free(p) for p in tcp) and all(udp_port_free(p) for p in udp)


def _lock_dir() -> Path:
    path = Path(tempfile.gettempdir()) / "uavdrop-sitl"
    path.mkdir(exist_ok=True)
    return path


def claim_instance(kind: SitlKind, first: int = 0) -> tuple[int, int]:
    """The lowest free instance N >= ``first`` and the descriptor of its held lock file.

    Closing the descriptor releases the claim. Raises :class:`SitlError` when none is free.
    """
    for n in range(first, MAX_INSTANCE[kind] + 1):
        fd = os.open(_lock_dir() / f"{kind}-{n}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        if instance_free(kind, n):
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return n, fd
        os.close(fd)
    raise SitlError(f"no free {kind} SITL instance in {first}..{MAX_INSTANCE[kind]}")


# --- process groups ---------------------------------------------------------------------------


def group_members(pgid: int) -> list[int]:
    """PIDs of the live (not zombie) processes in process group ``pgid``, from /proc."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # state ppid pgrp ...
        if fields[0] != "Z" and int(fields[2]) == pgid:
            members.append(int(entry.name))
    return members


def _tail(path: Path, lines: int = 25) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        return f"(no console log: {e})"
    return "\n".join(text.splitlines()[-lines:])


_LIVE: set[SitlProcess] = set()
_LIVE_LOCK = threading.Lock()


def _stop_all() -> None:
    with _LIVE_LOCK:
        live = list(_LIVE)
    for sitl in live:
        sitl.stop()


atexit.register(_stop_all)


# --- the process ------------------------------------------------------------------------------


@dataclass(eq=False)
class SitlProcess:
    """One SITL child process: started by :meth:`start` (or ``with``/``async with``).

    ``params``: for ArduCopter NAME VALUE lines of an extra .parm file (on top of the stock
    copter.parm), for PX4 ``PX4_PARAM_NAME=VALUE`` environment the start script applies; values
    in the parameters' own units. ``extra_args``: more start-script arguments (PX4: NAME=VALUE
    environment such as ``PX4_HOME_LAT=..``; ArduCopter: passed after ``--`` to arducopter).
    ``work_dir``: where the console log, the extra .parm and the SITL's working folder go; a
    fresh temporary folder when None, removed by :meth:`stop` unless ``keep_files``.
    ``ready_timeout_s``: the readiness wait of ``with``/``async with`` (None: do not wait).
    """

    kind: SitlKind
    params: Mapping[str, float | int | str] = field(default_factory=dict)
    extra_args: Sequence[str] = ()
    sitl_path: Path | None = None
    work_dir: Path | None = None
    keep_files: bool = False
    start_simulation: bool = True
    ready_timeout_s: float | None = 90.0
    instance: int = field(default=-1, init=False)
    """N, known after :meth:`start`."""
    readiness: Readiness | None = field(default=None, init=False)
    """What :meth:`wait_ready` saw, once it returned."""
    started_at: float = field(default=float("nan"), init=False)
    """time.monotonic() when the simulation started (ArduCopter: its first SERIAL0 client), s."""
    _proc: subprocess.Popen[bytes] | None = field(default=None, init=False, repr=False)
    _lock_fd: int = field(default=-1, init=False, repr=False)
    _root: Path | None = field(default=None, init=False, repr=False)
    _own_root: bool = field(default=False, init=False, repr=False)
    _pgid: int = field(default=-1, init=False, repr=False)

    # where things are

    @property
    def root(self) -> Path:
        """The folder holding console.log, the extra .parm and ``work/``."""
        if self._root is None:
            raise SitlError("the SITL has not been started")
        return self._root

    @property
    def console_log(self) -> Path:
        """The SITL's stdout and stderr."""
        return self.root / "console.log"

    @property
    def port(self) -> int:
        """The application's port: ArduCopter's SERIAL0 TCP port, PX4's onboard-link UDP port."""
        self._need_instance()
        return 5760 + 10 * self.instance if self.kind == "ardupilot" else 14540 + self.instance

    @property
    def url(self) -> str:
        """The application's pymavlink connection string (``tcp:`` or ``udpin:127.0.0.1:PORT``)."""
        scheme = "tcp" if self.kind == "ardupilot" else "udpin"
        return f"{scheme}:127.0.0.1:{self.port}"

    @property
    def gcs_port(self) -> int:
        """PX4: the UDP port its GCS link sends to; ArduCopter: its SERIAL1 TCP port."""
        self._need_instance()
        if self.kind == "ardupilot":
            return 5762 + 10 * self.instance
        return PX4_GCS_REMOTE_BASE + self.instance

    @property
    def ready_url(self) -> str:
        """The link the readiness check (or a GCS) uses, never the application's."""
        scheme = "tcp" if self.kind == "ardupilot" else "udpin"
        return f"{scheme}:127.0.0.1:{self.gcs_port}"

    @property
    def pid(self) -> int:
        """The child's PID (also its process group's id)."""
        if self._proc is None:
            raise SitlError("the SITL has not been started")
        return self._proc.pid

    @property
    def command(self) -> list[str]:
        """The start command (known after :meth:`start`)."""
        return list(self._command)

    _command: list[str] = field(default_factory=list, init=False, repr=False)

    def _need_instance(self) -> None:
        if self.instance < 0:
            raise SitlError("the SITL has not been started (no instance number yet)")

    def running(self) -> bool:
        """Whether the child is still running."""
        return self._proc is not None and self._proc.poll() is None

    def check_alive(self) -> None:
        """Raise :class:`SitlError` with the console's tail when the child has exited."""
        if self._proc is not None and self._proc.poll() is not None:
            raise SitlError(
                f"{self.kind} SITL exited with code {self._proc.returncode}; "
                f"console ({self.console_log}):\n{_tail(self.console_log)}"
            )

    # start and stop

    def start(self, start_timeout_s: float = 20.0) -> SitlProcess:
        """Start the SITL and return when its MAVLink ports are open (blocks up to the timeout)."""
        if self._proc is not None:
            raise SitlError("already started")
        folder = self.sitl_path if self.sitl_path is not None else sitl_dir()
        if folder is None:
            raise SitlError(
                f"no SITL folder: set ${ENV_VAR} or put the SITLs at "
                f"{repo_root().parent / 'shared' / 'sitl'}"
            )
        script = Path(folder) / START_SCRIPTS[self.kind]
        if not script.is_file():
            raise SitlError(f"no {script.name} in {folder}: the {self.kind} SITL is not there")
        self.instance, self._lock_fd = claim_instance(self.kind)
        try:
            self._launch(script)
            with _LIVE_LOCK:
                _LIVE.add(self)
            self._await_ports(start_timeout_s)
        except BaseException:
            self.stop()
            raise
        return self

    def _launch(self, script: Path) -> None:
        if self.work_dir is None:
            self._root = Path(tempfile.mkdtemp(prefix=f"uavdrop-{self.kind}{self.instance}-"))
            self._own_root = True
        else:
            self._root = Path(self.work_dir).resolve()
            self._root.mkdir(parents=True, exist_ok=True)
        work = self._root / "work"  # the start scripts wipe this at each start
        cmd = [str(script)]
        if self.kind == "ardupilot":
            cmd += ["-I", str(self.instance), "-d", str(work)]
            if self.params:
                parm = self._root / "extra.parm"
                parm.write_text("".join(f"{k} {v}\n" for k, v in self.params.items()))
                cmd += ["-p", str(parm)]
            if self.extra_args:
                cmd += ["--", *self.extra_args]
        else:
            cmd += ["-i", str(self.instance), "-d", str(work), "-g", str(self.gcs_port)]
            cmd += [f"PX4_PARAM_{k}={v}" for k, v in self.params.items()]
            cmd += list(self.extra_args)
        self._command = cmd
        with open(self.console_log, "wb") as log:
            self._proc = subprocess.Popen(  # noqa: S603 - our own start script
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                cwd=self._root,
                start_new_session=True,  # own session and process group: stop() ends it all
            )
        self._pgid = self._proc.pid

    def _await_ports(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        if self.kind == "ardupilot":
            while True:
                self.check_alive()
                try:
                    with socket.create_connection(("127.0.0.1", self.port), timeout=1.0) as s:
                        if self.start_simulation:
                            self.started_at = time.monotonic()
                            time.sleep(0.2)  # it notices the client, then simulates
                        s.close()
                    break
                except OSError:
                    pass
                if time.monotonic() > deadline:
                    raise SitlError(
                        f"ArduCopter SITL did not listen on TCP {self.port} within {timeout_s} s;"
                        f" console:\n{_tail(self.console_log)}"
                    )
                time.sleep(0.1)
            if not self.start_simulation:
                return
            while tcp_port_free(self.gcs_port):  # SERIAL1 opens once the simulation runs
                self.check_alive()
                if time.monotonic() > deadline:
                    raise SitlError(
                        f"ArduCopter SITL did not open SERIAL1 (TCP {self.gcs_port}); "
                        f"console:\n{_tail(self.console_log)}"
                    )
                time.sleep(0.1)
            return
        t_launch = time.monotonic()
        while udp_port_free(18570 + self.instance) or udp_port_free(14580 + self.instance):
            self.check_alive()
            if time.monotonic() > deadline:
                raise SitlError(
                    f"PX4 SITL did not bind its MAVLink ports within {timeout_s} s; "
                    f"console:\n{_tail(self.console_log)}"
                )
            time.sleep(0.1)
        self.started_at = t_launch

    def stop(self) -> None:
        """End the SITL's whole process group (SIGTERM, then SIGKILL after 3 s); idempotent.

        Also releases the instance's lock and removes a temporary work folder.
        """
        with _LIVE_LOCK:
            _LIVE.discard(self)
        proc, self._proc = self._proc, None
        if proc is not None:
            _kill_group(self._pgid, proc)
        if self._lock_fd >= 0:
            os.close(self._lock_fd)
            self._lock_fd = -1
        if self._own_root and not self.keep_files and self._root is not None:
            shutil.rmtree(self._root, ignore_errors=True)
            self._own_root = False

    def group_alive(self) -> bool:
        """Whether any process of the SITL's group is still running."""
        return self._pgid > 0 and bool(group_members(self._pgid))

    # readiness

    def wait_ready_sync(self, timeout_s: float = 90.0) -> Readiness:
        """Block until the vehicle is armable (see :func:`wait_ready`) and return what was seen."""
        self.readiness = wait_ready_blocking(
            self.ready_url, self.kind, timeout_s, alive=self.check_alive
        )
        return self.readiness

    async def wait_ready(self, timeout_s: float = 90.0) -> Readiness:
        """Wait until the vehicle is armable (see :func:`wait_ready`) and return what was seen."""
        self.readiness = await wait_ready(
            self.ready_url, self.kind, timeout_s, alive=self.check_alive
        )
        return self.readiness

    # context managers

    def __enter__(self) -> SitlProcess:
        self.start()
        try:
            if self.ready_timeout_s is not None:
                self.wait_ready_sync(self.ready_timeout_s)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    async def __aenter__(self) -> SitlProcess:
        try:
            await asyncio.to_thread(self.start)
            if self.ready_timeout_s is not None:
                await self.wait_ready(self.ready_timeout_s)
        except BaseException:
            self.stop()
            raise
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def _kill_group(pgid: int, proc: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    while time.monotonic() < deadline:
        proc.poll()
        if proc.returncode is not None and not group_members(pgid):
            return
        time.sleep(0.05)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=STOP_GRACE_S)
    deadline = time.monotonic() + STOP_GRACE_S
    while group_members(pgid) and time.monotonic() < deadline:
        time.sleep(0.05)


# --- readiness --------------------------------------------------------------------------------


@dataclass
class Readiness:
    """What the readiness check saw; times in s since the check began (time.monotonic())."""

    url: str
    kind: SitlKind
    ready_s: float = float("nan")
    heartbeat_s: float = float("nan")
    prearm_s: float = float("nan")
    ekf_s: float = float("nan")
    gps_fix_s: float = float("nan")
    local_position_s: float = float("nan")
    ready_for_takeoff_s: float = float("nan")
    autopilot_version: dict[str, Any] = field(default_factory=dict)
    events: list[tuple[float, str]] = field(default_factory=list)
    """(s, text): STATUSTEXTs, mode/state changes, conditions met or lost."""


def _decode_version(msg: Any) -> dict[str, Any]:
    v = int(msg.flight_sw_version)
    kinds = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}
    raw = bytes(msg.flight_custom_version)
    if all(32 <= b < 127 for b in raw.rstrip(b"\0")) and raw.rstrip(b"\0"):
        git = raw.rstrip(b"\0").decode()  # ArduPilot: the hash's first 8 characters
    else:
        git = raw[::-1].hex().rstrip("0") or "0"  # PX4: the hash's first 8 bytes, little-endian
    return {
        "flight_sw_version": f"{v >> 24 & 255}.{v >> 16 & 255}.{v >> 8 & 255}",
        "flight_sw_type": kinds.get(v & 255, str(v & 255)),
        "git": git,
        "os_sw_version": int(msg.os_sw_version),
        "board_version": int(msg.board_version),
        "capabilities": int(msg.capabilities),
    }


class _Check:
    """The readiness state machine, fed one message at a time."""

    def __init__(self, url: str, kind: SitlKind, t0: float) -> None:
        self.r = Readiness(url, kind)
        self.t0 = t0
        self.last: dict[str, float] = {}
        self.health = 0
        self.ekf_flags = 0
        self.fix = 0
        self.state = -1
        self.mode = -1
        self.ok_since: float | None = None
        self.was: dict[str, bool] = {}

    def event(self, now: float, text: str) -> None:
        self.r.events.append((round(now - self.t0, 3), text))

    def feed(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == MAV_TYPE_GCS or msg.autopilot == MAV_AUTOPILOT_INVALID:
                return
            if self.r.heartbeat_s != self.r.heartbeat_s:
                self.r.heartbeat_s = now - self.t0
            if (msg.system_status, msg.custom_mode) != (self.state, self.mode):
                self.state, self.mode = msg.system_status, msg.custom_mode
                self.event(
                    now,
                    f"HEARTBEAT system_status {msg.system_status} custom_mode {msg.custom_mode}"
                    f" base_mode {msg.base_mode}",
                )
        elif kind == "SYS_STATUS":
            self.health = int(msg.onboard_control_sensors_health)
        elif kind == "EKF_STATUS_REPORT":
            self.ekf_flags = int(msg.flags)
        elif kind == "GPS_RAW_INT":
            self.fix = int(msg.fix_type)
        elif kind == "STATUSTEXT":
            text = str(msg.text)
            self.event(now, f"STATUSTEXT {msg.severity} {text}")
            if (
                "Ready for takeoff" in text
                and self.r.ready_for_takeoff_s != self.r.ready_for_takeoff_s
            ):
                self.r.ready_for_takeoff_s = now - self.t0
        elif kind == "AUTOPILOT_VERSION" and not self.r.autopilot_version:
            self.r.autopilot_version = _decode_version(msg)
        self.last[kind] = now

    def fresh(self, kind: str, now: float) -> bool:
        return now - self.last.get(kind, -1e9) < STATUS_FRESH_S

    def conditions(self, now: float) -> dict[str, bool]:
        c = {
            "heartbeat": self.fresh("HEARTBEAT", now),
            "prearm": self.fresh("SYS_STATUS", now)
            and bool(self.health & MAV_SYS_STATUS_PREARM_CHECK),
            "gps_fix": self.fresh("GPS_RAW_INT", now) and self.fix >= 3,
            "local_position": self.fresh("LOCAL_POSITION_NED", now),
        }
        if self.r.kind == "ardupilot":
            c["ekf"] = (
                self.fresh("EKF_STATUS_REPORT", now)
                and self.ekf_flags & EKF_NEEDED == EKF_NEEDED
                and not self.ekf_flags & (EKF_UNINITIALIZED | EKF_CONST_POS_MODE)
            )
        return c

    def step(self, now: float) -> bool:
        """Update the condition times; True once all have held for READY_HOLD_S."""
        c = self.conditions(now)
        attrs = {"heartbeat": "heartbeat_s", "prearm": "prearm_s", "gps_fix": "gps_fix_s"}
        attrs |= {"local_position": "local_position_s", "ekf": "ekf_s"}
        for name, ok in c.items():
            if ok != self.was.get(name, False):
                self.event(now, f"{name} {'met' if ok else 'lost'}")
                if ok and name != "heartbeat":
                    setattr(self.r, attrs[name], now - self.t0)
            self.was[name] = ok
        if not all(c.values()):
            self.ok_since = None
            return False
        if self.ok_since is None:
            self.ok_since = now
        return now - self.ok_since >= READY_HOLD_S


def _connect(url: str, deadline: float, alive: Callable[[], None] | None) -> Any:
    from pymavlink import mavutil

    while True:
        if alive is not None:
            alive()
        try:
            return mavutil.mavlink_connection(
                url,
                source_system=245,
                source_component=191,
                dialect="ardupilotmega",
                autoreconnect=False,
            )
        except OSError as e:
            if time.monotonic() > deadline:
                raise SitlError(f"cannot connect to {url}: {e}") from e
            time.sleep(0.5)


def wait_ready_blocking(
    url: str,
    kind: SitlKind,
    timeout_s: float,
    *,
    alive: Callable[[], None] | None = None,
    cancel: threading.Event | None = None,
    log: TextIO | None = None,
) -> Readiness:
    """Block until the autopilot at ``url`` is armable; the connection is closed on return.

    ``url`` must be a link the application does not use (:attr:`SitlProcess.ready_url`). It sends
    a GCS HEARTBEAT at 1 Hz (PX4 sends STATUSTEXT only to links it hears one on), asks for
    SYS_STATUS, GPS_RAW_INT, LOCAL_POSITION_NED (and on ArduCopter EKF_STATUS_REPORT) at 4 Hz
    and for AUTOPILOT_VERSION once, and waits for the conditions of the module's doc to hold for
    :data:`READY_HOLD_S`. ``alive`` raises when the SITL died. Raises :class:`SitlError` after
    ``timeout_s`` (s) with the conditions not met.
    """
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    check = _Check(url, kind, t0)
    conn = _connect(url, deadline, alive)
    try:
        next_beat = next_request = 0.0
        target = 1
        wanted = [MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_LOCAL_POSITION_NED]
        if kind == "ardupilot":
            wanted.append(MSG_EKF_STATUS_REPORT)
        while True:
            now = time.monotonic()
            if cancel is not None and cancel.is_set():
                raise SitlError("readiness check cancelled")
            if alive is not None:
                alive()
            if now >= next_beat:
                conn.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_beat = now + 1.0
            if now >= next_request and check.r.heartbeat_s == check.r.heartbeat_s:
                for msg_id in wanted:
                    conn.mav.command_long_send(
                        target, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 250_000, 0, 0, 0, 0, 0
                    )
                if not check.r.autopilot_version:
                    conn.mav.command_long_send(
                        target,
                        1,
                        MAV_CMD_REQUEST_MESSAGE,
                        0,
                        MSG_AUTOPILOT_VERSION,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                next_request = now + 5.0  # again, in case it was not listening yet
            msg = conn.recv_match(blocking=True, timeout=0.1)
            now = time.monotonic()
            if msg is not None and msg.get_type() != "BAD_DATA":
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    target = msg.get_srcSystem()
                n_events = len(check.r.events)
                check.feed(msg, now)
                if log is not None:
                    for t, text in check.r.events[n_events:]:
                        print(f"[{t:7.2f}] {text}", file=log)
            n_events = len(check.r.events)
            ready = check.step(now)
            if log is not None:
                for t, text in check.r.events[n_events:]:
                    print(f"[{t:7.2f}] {text}", file=log)
            if ready:
                check.r.ready_s = now - t0
                return check.r
            if now > deadline:
                missing = [k for k, ok in check.conditions(now).items() if not ok]
                raise SitlError(
                    f"{kind} at {url} not ready after {timeout_s} s: missing {missing}; "
                    f"last events: {check.r.events[-8:]}"
                )
    finally:
        conn.close()


async def wait_ready(
    url: str,
    kind: SitlKind,
    timeout_s: float,
    *,
    alive: Callable[[], None] | None = None,
    log: TextIO | None = None,
) -> Readiness:
    """Wait until the autopilot at ``url`` is armable (:func:`wait_ready_blocking` in a thread).

    Cancelling the task stops the check within 0.1 s.
    """
    cancel = threading.Event()
    try:
        return await asyncio.to_thread(
            wait_ready_blocking, url, kind, timeout_s, alive=alive, cancel=cancel, log=log
        )
    finally:
        cancel.set()


def iter_live() -> Iterator[SitlProcess]:
    """The SITLs of this process that are running (for diagnostics)."""
    with _LIVE_LOCK:
        yield from list(_LIVE)
