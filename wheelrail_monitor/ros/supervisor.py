"""Process supervisor of the node graph (what ``ros2 launch`` does, for ``run``).

Each node runs in its own process group; output lines are prefixed with the node's name; a
death is reported and, by policy, restarted; :meth:`Graph.stop` escalates SIGINT, SIGTERM,
SIGKILL until no process is left. ``docs/ros_interface.md`` ("The process supervisor").
"""

from __future__ import annotations

import atexit
import collections
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import IO, Any

import rclpy
from rclpy.node import Node

from wheelrail_monitor.errors import ConfigError, GraphError
from wheelrail_monitor.ros.context import confine_dds_env, private_context
from wheelrail_monitor.ros.proctree import group_members
from wheelrail_monitor.ros.shm import clean_stale as clean_stale_shm
from wheelrail_monitor.ros.signals import StopSignals

RESTART_MODES = ("never", "on-failure")

#: Runs before the node's own program: asks the kernel to send SIGTERM to the process when the
#: thread of the supervisor that started it ends (supervisor killed outright), gives SIGINT and
#: SIGTERM their default disposition (a supervisor started as a background job of a
#: non-interactive shell has SIGINT ignored, which exec would pass on), then execs the node.
#: argv: <expected parent pid> <program> <args...>
_PDEATHSIG_TRAMPOLINE = (
    "import ctypes,os,signal,sys\n"
    "ctypes.CDLL(None,use_errno=True).prctl(1,int(signal.SIGTERM),0,0,0)\n"
    "signal.signal(signal.SIGINT,signal.SIG_DFL)\n"
    "signal.signal(signal.SIGTERM,signal.SIG_DFL)\n"
    "if os.getppid()!=int(sys.argv[1]):sys.exit(1)\n"
    "os.execvp(sys.argv[2],sys.argv[2:])\n"
)


@dataclass(frozen=True)
class RestartPolicy:
    """What the supervisor does when a node's process ends with a failure.

    Parameters
    ----------
    mode : {"on-failure", "never"}
        ``on-failure``: restart a process that ended with a non-zero status or by a signal
        (not one that exited 0, and never while the graph is stopping); ``never``: only report.
    max_restarts : int
        Restarts allowed per node over the graph's life; after that the node has *given up*.
    backoff : float
        Delay before the first restart [s].
    backoff_factor : float
        Each further restart waits this many times longer ...
    max_backoff : float
        ... but never longer than this [s].
    """

    mode: str = "on-failure"
    max_restarts: int = 3
    backoff: float = 0.5
    backoff_factor: float = 2.0
    max_backoff: float = 5.0

    def __post_init__(self) -> None:
        if self.mode not in RESTART_MODES:
            raise ConfigError(f"restart mode {self.mode!r} is not one of {', '.join(RESTART_MODES)}")
        if self.max_restarts < 0:
            raise ConfigError(f"max_restarts must be >= 0, got {self.max_restarts}")
        if not (self.backoff >= 0 and self.backoff_factor >= 1 and self.max_backoff >= 0):
            raise ConfigError(
                f"restart backoff must be >= 0 s with factor >= 1, got backoff={self.backoff}, "
                f"backoff_factor={self.backoff_factor}, max_backoff={self.max_backoff}"
            )

    def delay(self, restarts_done: int) -> float:
        """Seconds to wait before restart number ``restarts_done + 1``."""
        return float(min(self.backoff * self.backoff_factor**restarts_done, self.max_backoff))


#: Report a dead node, never restart it.
NEVER = RestartPolicy(mode="never", max_restarts=0)


def _param_text(value: Any) -> str:
    """A parameter value as ``-p name:=value`` text (ROS parses it as YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_param_text(v) for v in value) + "]"
    return str(value)


def script_command(script: str, module: str) -> tuple[str, ...]:
    """The command that runs console script ``script``: the one next to this interpreter (a
    venv's ``bin/``), else the one on ``PATH``, else ``python -m module`` with this interpreter.

    A console script's process is named as the script (``/proc/<pid>/comm``: what ``top`` and
    ``ps -e`` show), ``python -m`` makes every node a ``python3``.
    """
    here = Path(sys.executable).parent / script
    if here.is_file() and os.access(here, os.X_OK):
        return (str(here),)
    found = shutil.which(script)
    if found is not None:
        return (found,)
    return (sys.executable, "-m", module)


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: how to start its process.

    Parameters
    ----------
    name : str
        Name used in output prefixes, reports and :meth:`Graph.status` (the node module's own
        ROS node name unless ``node_name`` is given).
    command : sequence of str
        Program and its arguments: a console script (``("kalman_bank",)``, see
        :meth:`from_script`) or ``(sys.executable, "-m", "wheelrail_monitor.ros.nodes.kalman_node")``
        (see :meth:`from_module`).
    params_files : sequence of path, keyword-only
        ``--params-file F`` each, in order (later files win, as in ROS).
    remaps : mapping or sequence of pairs, keyword-only
        ``-r from:=to`` each.
    parameters : mapping, keyword-only
        ``-p name:=value`` each (values: bool, int, float, str or lists of them).
    args : sequence of str, keyword-only
        Extra program arguments, placed before ``--ros-args``.
    ros_args : sequence of str, keyword-only
        Extra ROS arguments appended after the others (e.g. ``("--log-level", "debug")``).
    node_name : str, optional, keyword-only
        Adds ``-r __node:=node_name`` (renames the node(s) of the process).
    env : mapping, keyword-only
        Extra environment variables of this process (over the graph's environment).
    restart : RestartPolicy, keyword-only
        Restart policy (default: on-failure, 3 restarts, 0.5 s back-off doubling to 5 s).
    required : bool, keyword-only
        If True, the node giving up (or dying under ``never``) is a graph failure
        (:meth:`Graph.failure`, :meth:`Graph.check`).
    patient : bool, keyword-only
        Its stop must not be cut short (the recorder closing its bag): :meth:`Graph.stop` sends
        it SIGINT with the others but neither SIGTERM nor SIGKILL before
        :attr:`StopTimeouts.patient` seconds, and a second signal to the supervisor does not
        hurry it.
    """

    name: str
    command: Sequence[str]
    params_files: Sequence[str | Path] = ()
    remaps: Mapping[str, str] | Sequence[tuple[str, str]] = ()
    parameters: Mapping[str, Any] = field(default_factory=dict)
    args: Sequence[str] = ()
    ros_args: Sequence[str] = ()
    node_name: str | None = None
    env: Mapping[str, str] = field(default_factory=dict)
    restart: RestartPolicy = field(default_factory=RestartPolicy)
    required: bool = True
    patient: bool = False

    def __post_init__(self) -> None:
        if not self.name or any(c.isspace() for c in self.name):
            raise ConfigError(f"node name {self.name!r} must be non-empty without spaces")
        if isinstance(self.command, str) or not self.command:
            raise ConfigError(f"node {self.name!r}: command must be a non-empty list of strings")
        remaps = self.remaps.items() if isinstance(self.remaps, Mapping) else self.remaps
        object.__setattr__(self, "command", tuple(str(c) for c in self.command))
        object.__setattr__(self, "params_files", tuple(str(p) for p in self.params_files))
        object.__setattr__(self, "remaps", tuple((str(a), str(b)) for a, b in remaps))
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))
        object.__setattr__(self, "args", tuple(self.args))
        object.__setattr__(self, "ros_args", tuple(self.ros_args))
        object.__setattr__(self, "env", MappingProxyType(dict(self.env)))

    @classmethod
    def from_module(cls, name: str, module: str, **kwargs: Any) -> NodeSpec:
        """A node run as ``python -m module`` with this interpreter."""
        return cls(name, (sys.executable, "-m", module), **kwargs)

    @classmethod
    def from_script(cls, name: str, script: str, module: str, **kwargs: Any) -> NodeSpec:
        """A node run through its console script (:func:`script_command`), so that ``ps`` and
        ``top`` show the node's name; ``python -m module`` if the script is not installed."""
        return cls(name, script_command(script, module), **kwargs)

    def ros_arguments(self) -> list[str]:
        """The ``--ros-args ...`` part of the command line (empty if there is nothing to pass)."""
        out: list[str] = []
        if self.node_name:
            out += ["-r", f"__node:={self.node_name}"]
        for f in self.params_files:
            out += ["--params-file", str(f)]
        remaps = self.remaps.items() if isinstance(self.remaps, Mapping) else self.remaps  # pairs after __post_init__
        for a, b in remaps:
            out += ["-r", f"{a}:={b}"]
        for k, v in self.parameters.items():
            out += ["-p", f"{k}:={_param_text(v)}"]
        out += list(self.ros_args)
        return ["--ros-args", *out] if out else []

    def argv(self) -> list[str]:
        """The full command line of the process."""
        return [*self.command, *self.args, *self.ros_arguments()]


@dataclass(frozen=True)
class StopTimeouts:
    """Seconds :meth:`Graph.stop` waits after each signal before the next one.

    Parameters
    ----------
    sigint : float
        After SIGINT (what Ctrl-C sends; rclpy nodes shut down cleanly, the recorder closes
        its bag) [s].
    sigterm : float
        After SIGTERM [s].
    sigkill : float
        After SIGKILL, for the kernel to reap [s].
    patient : float
        How long a ``patient`` process may take to end after SIGINT before it is killed [s].
    """

    sigint: float = 5.0
    sigterm: float = 3.0
    sigkill: float = 2.0
    patient: float = 60.0


@dataclass(frozen=True)
class Endpoints:
    """Minimum numbers of publishers and subscribers a topic must have to count as connected."""

    publishers: int = 0
    subscribers: int = 0


@dataclass(frozen=True)
class NodeExit:
    """Report of one end of a node's process.

    Attributes
    ----------
    name, pid : str, int
        Which node and process.
    returncode : int
        Exit status (negative: killed by that signal).
    signal : str or None
        Name of the signal that killed it (``"SIGKILL"``), if any.
    stderr_tail : tuple of str
        Its last stderr lines.
    restarts : int
        Restarts done before this exit.
    action : str
        ``"restart"`` (will be restarted after ``delay`` s), ``"gave-up"`` (failed, no more
        restarts), ``"done"`` (exited 0), ``"stopped"`` (ended by :meth:`Graph.stop`).
    delay : float
        Seconds until the restart (``action == "restart"``).
    """

    name: str
    pid: int
    returncode: int
    signal: str | None
    stderr_tail: tuple[str, ...]
    restarts: int
    action: str
    delay: float = 0.0

    @property
    def failed(self) -> bool:
        """True if the process ended badly (non-zero status or signal) on its own."""
        return self.action in ("restart", "gave-up")

    def reason(self) -> str:
        """``"exited with status 3"`` or ``"killed by SIGKILL"``."""
        if self.signal is not None:
            return f"killed by {self.signal}"
        return f"exited with status {self.returncode}"

    def describe(self) -> str:
        """One line (plus the stderr tail, indented) saying which node ended, why and what next."""
        what = {
            "restart": f"restarting in {self.delay:g} s (restart {self.restarts + 1})",
            "gave-up": f"not restarted (after {self.restarts} restart(s))",
            "done": "finished",
            "stopped": "stopped",
        }[self.action]
        text = f"node '{self.name}' (pid {self.pid}) {self.reason()}; {what}"
        if self.failed and self.stderr_tail:
            text += "; last stderr:\n" + "\n".join(f"    {ln}" for ln in self.stderr_tail)
        return text


@dataclass(frozen=True)
class NodeStatus:
    """State of one node now (:meth:`Graph.status`).

    ``state`` is ``"running"``, ``"restart-pending"``, ``"done"`` (exited 0), ``"failed"``
    (gave up), ``"stopped"`` or ``"not-started"``.
    """

    name: str
    state: str
    pid: int | None
    restarts: int
    returncode: int | None


def _signal_name(returncode: int) -> str | None:
    if returncode >= 0:
        return None
    try:
        return signal.Signals(-returncode).name
    except ValueError:
        return f"signal {-returncode}"


class _Proc:
    """Mutable state of one node (guarded by the graph's lock)."""

    def __init__(self, spec: NodeSpec, tail: int) -> None:
        self.spec = spec
        self.popen: subprocess.Popen[bytes] | None = None
        self.pgids: set[int] = set()
        self.readers: list[threading.Thread] = []
        self.stderr_tail: collections.deque[str] = collections.deque(maxlen=tail)
        self.restarts = 0
        self.state = "not-started"
        self.returncode: int | None = None
        self.next_start = 0.0


LineSink = Callable[[str, str, str], None]


class Graph:
    """A set of node processes, started, watched, restarted and stopped together.

    Parameters
    ----------
    specs : iterable of NodeSpec
        The nodes; names must be unique.
    domain_id : int, optional, keyword-only
        ``ROS_DOMAIN_ID`` of every process (and of the supervisor node); from the environment
        when omitted.
    env : mapping, optional, keyword-only
        Base environment of the processes (``os.environ`` when omitted); DDS is confined with
        :func:`~wheelrail_monitor.ros.context.confine_dds_env` (a user's explicit
        ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is kept) and ``PYTHONUNBUFFERED=1`` is set so lines
        arrive as they are written.
    on_line : callable(name, stream, line), optional, keyword-only
        Receives every output line (``stream`` is ``"stdout"`` or ``"stderr"``; supervisor
        reports come as name ``"launch"``, stream ``"stderr"``).  Default: write
        ``[name] line`` to the supervisor's stdout or stderr.
    on_exit : callable(NodeExit), optional, keyword-only
        Called (from the monitor thread) when a process ends on its own.
    stop_timeouts : StopTimeouts, keyword-only
        Escalation delays of :meth:`stop`.
    poll_interval : float, keyword-only
        Seconds between two looks of the monitor thread.
    handle_signals : bool, keyword-only
        Install SIGINT/SIGTERM/SIGHUP handlers in :meth:`start` (main thread only): the first
        signal raises ``KeyboardInterrupt`` in the main thread (so ``try/finally`` or ``with``
        stops the graph); a signal arriving while :meth:`stop` runs makes it escalate at once.
    stderr_tail : int, keyword-only
        Number of last stderr lines kept for death reports.
    """

    def __init__(
        self,
        specs: Iterable[NodeSpec],
        *,
        domain_id: int | None = None,
        env: Mapping[str, str] | None = None,
        on_line: LineSink | None = None,
        on_exit: Callable[[NodeExit], None] | None = None,
        stop_timeouts: StopTimeouts = StopTimeouts(),
        poll_interval: float = 0.05,
        handle_signals: bool = True,
        stderr_tail: int = 20,
    ) -> None:
        specs = list(specs)
        names = [s.name for s in specs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"node names must be unique: {', '.join(dup)}")
        self._procs = {s.name: _Proc(s, stderr_tail) for s in specs}
        base = dict(os.environ if env is None else env)
        if domain_id is None and base.get("ROS_DOMAIN_ID", "").strip():
            try:
                domain_id = int(base["ROS_DOMAIN_ID"])
            except ValueError:
                raise ConfigError(f"ROS_DOMAIN_ID={base['ROS_DOMAIN_ID']!r} is not an integer") from None
        self.domain_id = domain_id
        confine_dds_env(base)
        if domain_id is not None:
            base["ROS_DOMAIN_ID"] = str(domain_id)
        base["PYTHONUNBUFFERED"] = "1"
        self._env = base
        self._on_line = on_line or self._print_line
        self._on_exit = on_exit
        self._timeouts = stop_timeouts
        self._poll = poll_interval
        self._handle_signals = handle_signals
        self._lock = threading.RLock()
        self._print_lock = threading.Lock()
        self._exits: list[NodeExit] = []
        self._stopping = False
        self._hurry = threading.Event()
        self._monitor: threading.Thread | None = None
        self._quit = threading.Event()
        self._signals = StopSignals(self._on_signal, signals=(signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
        self._ros: tuple[ExitStack, Node] | None = None  # (its private context, node) of the supervisor
        self._started = False
        self._stopped = False

    # ---------------------------------------------------------------------------- output

    def _print_line(self, name: str, stream: str, line: str) -> None:
        out = sys.stdout if stream == "stdout" else sys.stderr
        with self._print_lock:
            try:
                out.write(f"[{name}] {line}\n")
                out.flush()
            except (OSError, ValueError):
                pass  # the supervisor's own output is gone; keep supervising

    def _report(self, text: str) -> None:
        for line in text.splitlines():
            self._on_line("launch", "stderr", line)

    def _reader(self, proc: _Proc, pipe: IO[bytes], stream: str) -> None:
        name = proc.spec.name
        try:
            for raw in iter(pipe.readline, b""):
                line = raw.decode("utf-8", "replace").rstrip("\r\n")
                if stream == "stderr":
                    proc.stderr_tail.append(line)
                self._on_line(name, stream, line)
        except (OSError, ValueError):
            pass
        finally:
            pipe.close()

    # ---------------------------------------------------------------------------- start

    @property
    def env(self) -> Mapping[str, str]:
        """The environment every process starts with (before its spec's own ``env``)."""
        return MappingProxyType(self._env)

    def _spawn(self, proc: _Proc) -> None:
        spec = proc.spec
        env = dict(self._env)
        env.update(spec.env)
        argv = spec.argv()
        launcher = [sys.executable, "-I", "-S", "-c", _PDEATHSIG_TRAMPOLINE, str(os.getpid())]
        try:
            popen = subprocess.Popen(
                [*launcher, *argv],
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                start_new_session=True,
                close_fds=True,
            )
        except OSError as exc:
            raise GraphError(f"cannot start node '{spec.name}' ({argv[0]}): {exc}") from None
        proc.popen = popen
        proc.pgids.add(popen.pid)
        proc.state = "running"
        proc.returncode = None
        proc.stderr_tail.clear()
        assert popen.stdout is not None and popen.stderr is not None  # PIPE given above
        proc.readers = [
            threading.Thread(
                target=self._reader, args=(proc, popen.stdout, "stdout"), name=f"{spec.name}-stdout", daemon=True
            ),
            threading.Thread(
                target=self._reader, args=(proc, popen.stderr, "stderr"), name=f"{spec.name}-stderr", daemon=True
            ),
        ]
        for t in proc.readers:
            t.start()

    def start(self) -> None:
        """Start every node, the monitor thread and (in the main thread) the signal handlers.

        Raises
        ------
        GraphError
            A program cannot be started (not found, not executable); the nodes already
            started are stopped again.
        """
        if self._started:
            raise GraphError("graph already started")
        self._started = True
        if self._handle_signals:
            self._signals.install()  # main thread only
        atexit.register(self.stop)
        try:
            with self._lock:
                for proc in self._procs.values():  # all programs exist before any starts
                    self._check_program(proc.spec)
                for proc in self._procs.values():
                    self._spawn(proc)
        except BaseException:
            self.stop()
            raise
        self._monitor = threading.Thread(target=self._watch, name="graph-monitor", daemon=True)
        self._monitor.start()

    @staticmethod
    def _check_program(spec: NodeSpec) -> None:
        prog = spec.command[0]
        if shutil.which(prog) is None:
            raise GraphError(f"cannot start node '{spec.name}': program {prog!r} not found or not executable")

    @property
    def signal_received(self) -> signal.Signals | None:
        """The first stop signal the graph's handlers received (``None``: none yet)."""
        if not self._signals.requested or self._signals.signum is None:
            return None
        return signal.Signals(self._signals.signum)

    def _on_signal(self, signum: int, _repeated: bool) -> None:
        if self._stopping:
            self._hurry.set()  # a signal while stopping: escalate now
            return
        raise KeyboardInterrupt(f"received {signal.Signals(signum).name}")

    # ---------------------------------------------------------------------------- watch

    def _watch(self) -> None:
        # The thread lives until stop() has finished signalling: the processes it restarted
        # carry PR_SET_PDEATHSIG, which fires when *this thread* ends.
        while not self._quit.is_set():
            with self._lock:
                if not self._stopping:
                    self._watch_once()
            self._quit.wait(self._poll)

    def _watch_once(self) -> None:
        now = time.monotonic()
        for proc in self._procs.values():
            if proc.state == "running" and proc.popen is not None and proc.popen.poll() is not None:
                self._handle_exit(proc)
            elif proc.state == "restart-pending" and now >= proc.next_start:
                proc.restarts += 1
                try:
                    self._spawn(proc)
                except GraphError as exc:
                    proc.state = "failed"
                    self._report(str(exc))
                else:
                    pid = proc.popen.pid if proc.popen is not None else -1
                    self._report(f"restarted node '{proc.spec.name}' (pid {pid})")

    def _handle_exit(self, proc: _Proc) -> None:
        assert proc.popen is not None
        popen = proc.popen
        rc = popen.returncode
        if group_members(popen.pid):  # the node is gone; what it left in its group is orphaned
            try:
                os.killpg(popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for t in proc.readers:  # let the readers drain the last lines (EOF follows the exit)
            t.join(timeout=2.0)
        policy = proc.spec.restart
        proc.returncode = rc
        if rc == 0:
            action, delay = "done", 0.0
            proc.state = "done"
        elif policy.mode == "on-failure" and proc.restarts < policy.max_restarts:
            action, delay = "restart", policy.delay(proc.restarts)
            proc.state = "restart-pending"
            proc.next_start = time.monotonic() + delay
        else:
            action, delay = "gave-up", 0.0
            proc.state = "failed"
        ex = NodeExit(
            proc.spec.name, popen.pid, rc, _signal_name(rc), tuple(proc.stderr_tail), proc.restarts, action, delay
        )
        self._exits.append(ex)
        self._report(ex.describe())
        if self._on_exit is not None:
            self._on_exit(ex)

    # ---------------------------------------------------------------------------- queries

    def status(self) -> dict[str, NodeStatus]:
        """Current state of every node, by name."""
        with self._lock:
            return {
                n: NodeStatus(n, p.state, p.popen.pid if p.popen else None, p.restarts, p.returncode)
                for n, p in self._procs.items()
            }

    def pids(self) -> dict[str, int]:
        """Process id of every node process that is running now."""
        return {n: s.pid for n, s in self.status().items() if s.state == "running" and s.pid is not None}

    def process_groups(self) -> list[int]:
        """Every process group this graph has created (one per process start)."""
        with self._lock:
            return sorted(g for p in self._procs.values() for g in p.pgids)

    def exits(self) -> list[NodeExit]:
        """Every process end seen so far, in order."""
        with self._lock:
            return list(self._exits)

    def failure(self) -> NodeExit | None:
        """The first exit of a required node that will not be restarted, if any."""
        with self._lock:
            for ex in self._exits:
                if ex.action == "gave-up" and self._procs[ex.name].spec.required:
                    return ex
        return None

    def check(self) -> None:
        """Raise :class:`GraphError` if a required node has failed for good."""
        ex = self.failure()
        if ex is not None:
            raise GraphError(
                f"node '{ex.name}' {ex.reason()} and is not restarted"
                + (f" (last stderr: {ex.stderr_tail[-1]})" if ex.stderr_tail else "")
            )

    def wait(self, timeout: float | None = None) -> bool:
        """Block until no node is running or pending a restart, a required node failed, or
        ``timeout`` seconds passed.

        Returns
        -------
        bool
            True if the graph has ended (all processes done or failed), False on timeout
            or on a required failure while others still run (see :meth:`failure`).
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            states = {s.state for s in self.status().values()}
            if not states & {"running", "restart-pending"}:
                return True
            if self.failure() is not None:
                return False
            if deadline is not None and time.monotonic() >= deadline:
                return False
            time.sleep(self._poll)

    # ---------------------------------------------------------------------------- connect

    def _ros_node(self) -> Node:
        if self._ros is None:
            stack = ExitStack()  # the supervisor's own participant stays on this host too
            ctx = stack.enter_context(private_context(self.domain_id))
            try:
                node = rclpy.create_node(
                    f"_wheelrail_supervisor_{os.getpid()}", context=ctx, start_parameter_services=False
                )
            except BaseException:
                stack.close()
                raise
            self._ros = (stack, node)
        return self._ros[1]

    def connection_state(self, checks: Mapping[str, Endpoints | tuple[int, int]]) -> dict[str, tuple[int, int]]:
        """Publisher and subscriber counts now of each topic in ``checks``."""
        node = self._ros_node()
        return {t: (node.count_publishers(t), node.count_subscribers(t)) for t in checks}

    def wait_until_connected(self, checks: Mapping[str, Endpoints | tuple[int, int]], timeout: float) -> float:
        """Wait until each topic has at least the given publishers and subscribers.

        Parameters
        ----------
        checks : mapping topic -> Endpoints or (publishers, subscribers)
            Minimum counts, e.g. ``{"/wheelset/imu": Endpoints(publishers=1, subscribers=1)}``;
            counts are seen from a supervisor rclpy node on the graph's domain (which itself
            has no publisher or subscription).
        timeout : float
            Seconds.

        Returns
        -------
        float
            Seconds it took.

        Raises
        ------
        GraphError
            Not connected within ``timeout`` (the message lists each unmet topic with its counts
            and every node that has died), or a required node failed for good meanwhile.
        """
        want = {t: (c if isinstance(c, Endpoints) else Endpoints(*c)) for t, c in checks.items()}
        t0 = time.monotonic()
        while True:
            self.check()
            have = self.connection_state(want)
            unmet = [
                f"{t} has {have[t][0]}/{e.publishers} publishers, {have[t][1]}/{e.subscribers} subscribers"
                for t, e in want.items()
                if have[t][0] < e.publishers or have[t][1] < e.subscribers
            ]
            if not unmet:
                return time.monotonic() - t0
            if time.monotonic() - t0 >= timeout:
                dead = [f"{ex.name} {ex.reason()}" for ex in self.exits() if ex.failed]
                raise GraphError(
                    f"graph not connected after {timeout:g} s: "
                    + "; ".join(unmet)
                    + (f" (nodes that died: {', '.join(dead)})" if dead else "")
                )
            time.sleep(0.05)

    # ---------------------------------------------------------------------------- stop

    def _live_groups(self, *, patient: bool | None = None) -> list[int]:
        """Process groups with a member; only the patient (or impatient) ones if ``patient`` is given."""
        with self._lock:
            groups = sorted(
                g for p in self._procs.values() if patient is None or p.spec.patient == patient for g in p.pgids
            )
        return [g for g in groups if group_members(g)]

    def _reap(self) -> None:
        with self._lock:
            for proc in self._procs.values():
                if proc.popen is not None and proc.popen.poll() is not None and proc.state == "running":
                    proc.state = "stopped"
                    proc.returncode = proc.popen.returncode
                elif proc.state == "restart-pending":
                    proc.state = "stopped"

    def _signal_groups(self, sig: signal.Signals, wait: float, *, patient: bool | None = False) -> list[int]:
        """Send ``sig`` to the live groups (``patient``: all if None, else only the patient or the
        other ones), wait up to ``wait`` s for them; return those still alive."""
        for g in self._live_groups(patient=patient):
            try:
                os.killpg(g, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + wait
        while True:
            self._reap()
            live = self._live_groups(patient=patient)
            hurried = self._hurry.is_set() and sig != signal.SIGKILL and patient is not True
            if not live or time.monotonic() >= deadline or hurried:
                return live
            time.sleep(0.02)

    def stop(self) -> dict[str, int | None]:
        """Stop every process: SIGINT, then SIGTERM, then SIGKILL to each process group.

        Each step waits up to its :class:`StopTimeouts` value for all groups to be empty
        (a second SIGINT/SIGTERM to the supervisor skips the waiting).  Safe to call more
        than once, and from ``finally`` blocks.

        Returns
        -------
        dict
            Last return code of each node's process (``None`` if it never ran; negative:
            signal).
        """
        with self._lock:
            first = not self._stopped
            self._stopping = True
            self._stopped = True
        if first:
            try:
                for g in self._live_groups(patient=True):  # the patient ones start closing at once
                    try:
                        os.killpg(g, signal.SIGINT)
                    except (ProcessLookupError, PermissionError):
                        pass
                live = self._signal_groups(signal.SIGINT, self._timeouts.sigint)
                if live:
                    self._report(f"process groups {live} still alive after SIGINT; sending SIGTERM")
                    live = self._signal_groups(signal.SIGTERM, self._timeouts.sigterm)
                if live:
                    self._report(f"process groups {live} still alive after SIGTERM; sending SIGKILL")
                    live = self._signal_groups(signal.SIGKILL, self._timeouts.sigkill)
                if live:
                    self._report(f"process groups {live} survived SIGKILL")
                live = self._signal_groups(signal.SIGCONT, self._timeouts.patient, patient=True)
                if live:  # a patient process that hangs: it had its time
                    self._report(
                        f"process groups {live} still alive {self._timeouts.patient:g} s after SIGINT; SIGKILL"
                    )
                    self._signal_groups(signal.SIGKILL, self._timeouts.sigkill, patient=True)
                with self._lock:
                    procs = list(self._procs.values())
                for proc in procs:
                    if proc.popen is not None:
                        try:
                            proc.popen.wait(timeout=1.0)
                        except subprocess.TimeoutExpired:
                            pass
                        for t in proc.readers:
                            t.join(timeout=1.0)
                self._reap()
            finally:
                self._quit.set()
                if self._monitor is not None and self._monitor is not threading.current_thread():
                    self._monitor.join(timeout=5.0)
                self._shutdown_ros()
                clean_stale_shm()  # what Fast DDS left of the killed processes in /dev/shm
                self._signals.restore()  # main thread only
                atexit.unregister(self.stop)
        with self._lock:
            return {n: p.returncode for n, p in self._procs.items()}

    def _shutdown_ros(self) -> None:
        if self._ros is not None:
            stack, node = self._ros
            self._ros = None
            try:
                node.destroy_node()
            finally:
                stack.close()

    def __enter__(self) -> Graph:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
