"""The ``wheelrail-monitor`` command line (CONTRACT section 2).

Each subcommand's options are declared here; its work lives in the module named in
:data:`COMMANDS`, imported only when that subcommand runs (so ``--help`` and the physics demo
do not pay for rclpy). Every :class:`~wheelrail_monitor.errors.WheelrailError` becomes one line
on stderr and exit status 2. Ctrl-C: ``run`` and ``echo`` exit 130 (``run`` 143 on SIGTERM)
after cleaning up; ``record`` and ``play`` stop cleanly and exit 0, as ``ros2 bag`` does.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence

from wheelrail_monitor import __version__
from wheelrail_monitor.errors import WheelrailError

PROG = "wheelrail-monitor"

#: subcommand -> "module:function"; the function takes the parsed namespace, returns the exit code.
COMMANDS: dict[str, str] = {
    "run": "wheelrail_monitor.app.run:cmd_run",
    "echo": "wheelrail_monitor.ros.echo:cmd_echo",
    "record": "wheelrail_monitor.bag.cli:cmd_record",
    "play": "wheelrail_monitor.bag.cli:cmd_play",
    "info": "wheelrail_monitor.bag.cli:cmd_info",
    "recover": "wheelrail_monitor.bag.cli:cmd_recover",
    "analyze": "wheelrail_monitor.app.analyze_entry:cmd_analyze",  # starts the plot child, then imports
    "fleet": "wheelrail_monitor.app.fleet:cmd_fleet",
}


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line and exit 2 (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not x > 0 or x != x or x == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive finite number: {text!r}")
    return x


def _finite(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if x != x or x in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number: {text!r}")
    return x


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive whole number: {text!r}")
    return n


def _topic_count(text: str) -> tuple[str, int]:
    topic, sep, count = text.rpartition("=")
    if not sep or not topic.startswith("/"):
        raise argparse.ArgumentTypeError(f"want TOPIC=N with an absolute topic name, got {text!r}")
    try:
        n = int(count)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number of subscribers: {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"a subscriber count must be >= 0: {text!r}")
    return topic, n


def _non_negative(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not x >= 0 or x == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a non-negative finite number: {text!r}")
    return x


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0: {text!r}")
    return n


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (also used by the docs and the tests)."""
    p = _Parser(prog=PROG, description="Wheel-rail adhesion condition monitoring (ROS 2 Jazzy).")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    r = sub.add_parser("run", help="start the node graph on a scenario")
    r.add_argument(
        "--params",
        action="append",
        default=[],
        metavar="FILE",
        help="ROS 2 params file; several merge in order (later wins)",
    )
    r.add_argument("--scenario", metavar="FILE", help="scenario YAML (CONTRACT section 4)")
    r.add_argument("--curve", metavar="NAME", help="one rail condition for the whole run")
    r.add_argument("--duration", type=_positive, metavar="S", help="simulated seconds")
    r.add_argument("--speedup", type=_positive, metavar="X", help="simulated time per wall time")
    r.add_argument("--record", metavar="DIR", help="record every topic of the graph to DIR")
    r.add_argument("--force", action="store_true", help="overwrite an existing bag")
    r.add_argument("--replay", metavar="BAG", help="feed the estimation nodes from a bag")
    r.add_argument(
        "--single-process", action="store_true", help="all nodes in one process on one executor (deterministic)"
    )
    r.add_argument(
        "--physics-only", action="store_true", help="no ROS: run the simulator and controller core and print a table"
    )
    r.add_argument("--quiet", action="store_true", help="no live view, summary only")
    r.add_argument(
        "--restart",
        choices=("on-failure", "never"),
        default="on-failure",
        help="what to do when a node process dies (default: restart it, the monitor keeps running)",
    )
    r.add_argument(
        "--max-restarts",
        type=_count,
        default=3,
        metavar="N",
        help="restarts allowed per node under --restart on-failure (default 3)",
    )

    e = sub.add_parser("echo", help="print messages of a live topic like ros2 topic echo")
    e.add_argument("topic", help="name of the topic to listen to (e.g. /adhesion/estimate)")
    e.add_argument("message_type", nargs="?", help="pkg/msg/Type (default: from the graph, waiting for the topic)")
    e.add_argument("--once", action="store_true", help="print the first message received and exit")
    e.add_argument(
        "--timeout",
        type=_positive,
        metavar="S",
        help="end after S wall seconds with what was printed (status 2 if the topic never appeared)",
    )
    e.add_argument("--csv", action="store_true", help="comma-separated values instead of YAML")
    e.add_argument("--field", metavar="a.b", help="print only this field of the message")
    e.add_argument("-f", "--full-length", action="store_true", help="do not truncate arrays, sequences and strings")
    e.add_argument(
        "-l",
        "--truncate-length",
        type=_count,
        default=128,
        metavar="N",
        help="truncate arrays, sequences and strings to N (default 128)",
    )
    e.add_argument("--no-arr", action="store_true", help="do not print arrays and sequences")
    e.add_argument("--no-str", action="store_true", help="do not print strings")
    e.add_argument("--flow-style", action="store_true", help="YAML flow style")
    e.add_argument(
        "--filter",
        dest="filter_expr",
        metavar="EXPR",
        help="print only the messages for which this expression over m is true (a safe subset of Python)",
    )
    e.add_argument("-i", "--include-message-info", action="store_true", help="also print the message info (timestamps)")
    e.add_argument("--raw", action="store_true", help="print the serialised bytes")
    e.add_argument(
        "--qos-profile",
        choices=(
            "unknown",
            "default",
            "system_default",
            "sensor_data",
            "services_default",
            "parameters",
            "parameter_events",
            "action_status_default",
            "best_available",
        ),
        help="QoS preset to subscribe with (default: matched to the publishers; sensor_data under the other --qos-*)",
    )
    e.add_argument("--qos-depth", type=_count, metavar="N", help="queue size (overrides the preset's)")
    e.add_argument(
        "--qos-history",
        choices=("system_default", "keep_last", "keep_all", "unknown"),
        help="history policy (overrides the preset's)",
    )
    e.add_argument(
        "--qos-reliability",
        choices=("system_default", "reliable", "best_effort", "unknown", "best_available"),
        help="reliability policy (overrides the preset's)",
    )
    e.add_argument(
        "--qos-durability",
        choices=("system_default", "transient_local", "volatile", "unknown", "best_available"),
        help="durability policy (overrides the preset's)",
    )

    rec = sub.add_parser("record", help="record live topics to a bag (ros2 bag record's options)")
    rec.add_argument("topics_positional", nargs="*", default=[], metavar="TOPIC", help="topics to record")
    rec.add_argument(
        "-o", "--output", metavar="DIR", help="the bag directory (default: rosbag2_YYYY_MM_DD-HH_MM_SS, as rosbag2)"
    )
    rec.add_argument(
        "-s", "--storage", default="mcap", choices=("mcap",), help="storage plugin; only mcap is available (default)"
    )
    rec.add_argument("--topics", nargs="+", default=[], metavar="T", help="topics to record")
    rec.add_argument("-a", "--all", "--all-topics", dest="all", action="store_true", help="record every topic")
    rec.add_argument("-e", "--regex", metavar="REGEX", help="also record the topics matching this (re.search)")
    rec.add_argument(
        "-x",
        "--exclude-regex",
        "--exclude",
        dest="exclude",
        metavar="REGEX",
        help="topics matching this are not recorded (needs --all or --regex, as rosbag2)",
    )
    rec.add_argument(
        "--exclude-topics", nargs="+", default=[], metavar="T", help="topics not recorded (needs --all or --regex)"
    )
    rec.add_argument(
        "--include-hidden-topics", action="store_true", help="also record hidden topics (a name part starting with _)"
    )
    rec.add_argument(
        "--duration",
        type=_positive,
        metavar="S",
        help="stop S seconds of wall time after the start (discovering the topics is part of it)",
    )
    rec.add_argument("--force", action="store_true", help="overwrite an existing bag")
    rec.add_argument(
        "--use-sim-time",
        action="store_true",
        help="log times from /clock (default: system time); messages before the first /clock are held",
    )
    rec.add_argument(
        "-b",
        "--max-bag-size",
        type=_count,
        default=0,
        metavar="BYTES",
        help="split: start DIR_<n+1>.mcap once a file holds BYTES (0: never, default)",
    )
    rec.add_argument(
        "-d",
        "--max-bag-duration",
        type=_non_negative,
        default=0.0,
        metavar="S",
        help="split: start the next file once one spans S seconds of log time (0: never, default)",
    )
    rec.add_argument(
        "--storage-preset-profile",
        choices=("none", "fastwrite", "zstd_fast", "zstd_small"),
        default="none",
        help="MCAP writer preset (docs/bags.md: what each sets here)",
    )
    rec.add_argument(
        "--qos-profile-overrides-path",
        metavar="FILE",
        help="YAML: topic -> QoS profile to subscribe with (rosbag2's form)",
    )
    rec.add_argument(
        "--start-paused",
        action="store_true",
        help="record nothing until the ~/resume service (std_srvs/srv/Empty) is called",
    )
    rec.add_argument(
        "--chunk-size",
        type=_positive_int,
        default=None,
        metavar="BYTES",
        help="uncompressed MCAP chunk size (default 1 MiB, or the preset's); a killed recorder loses at most one chunk",
    )
    rec.add_argument(
        "--chunk-interval",
        type=_non_negative,
        default=1.0,
        metavar="S",
        help="also close a chunk once it spans S seconds of log time (the most a killed recorder loses; 0: off)",
    )

    pl = sub.add_parser("play", help="publish bags' messages with their recorded timing (ros2 bag play's options)")
    pl.add_argument("bags", nargs="+", metavar="BAG", help="bag directories or .mcap files (several: merged by time)")
    pl.add_argument("-s", "--storage", default="mcap", choices=("mcap",), help="storage plugin (only mcap)")
    pl.add_argument("-r", "--rate", type=_positive, default=1.0, metavar="R", help="speed factor (default 1)")
    pl.add_argument("-l", "--loop", action="store_true", help="play again from the start until stopped")
    pl.add_argument("--topics", nargs="+", default=[], metavar="T", help="only these topics")
    pl.add_argument("-e", "--regex", metavar="REGEX", help="only the topics matching this (with --topics: or)")
    pl.add_argument("-x", "--exclude-regex", metavar="REGEX", help="not the topics matching this")
    pl.add_argument("--exclude-topics", nargs="+", default=[], metavar="T", help="not these topics")
    pl.add_argument("--start-offset", type=_non_negative, default=0.0, metavar="S", help="skip S s of bag time")
    pl.add_argument(
        "--playback-duration",
        type=_finite,
        default=-1.0,
        metavar="S",
        help="play at most S s of bag time from the start (negative: all, default)",
    )
    pl.add_argument(
        "--playback-until-sec", type=_finite, default=None, metavar="T", help="play no message logged after T [s]"
    )
    pl.add_argument(
        "--playback-until-nsec", type=int, default=None, metavar="T", help="play no message logged after T [ns]"
    )
    pl.add_argument(
        "--clock",
        type=_positive,
        nargs="?",
        const=40.0,
        default=0.0,
        metavar="HZ",
        help="publish /clock from bag time at HZ (default 40 if given without a rate)",
    )
    pl.add_argument("-p", "--start-paused", action="store_true", help="start paused (~/resume, ~/play_next)")
    pl.add_argument(
        "-m", "--remap", nargs="+", default=[], metavar="OLD:=NEW", help="topic remappings of the player node"
    )
    pl.add_argument("--qos-profile-overrides-path", metavar="FILE", help="YAML: topic -> QoS profile to publish with")
    pl.add_argument(
        "--wait-for-subscribers",
        type=_non_negative,
        default=0.0,
        metavar="S",
        help="wait up to S seconds until every played topic has a subscriber",
    )
    pl.add_argument(
        "--expect-subscribers",
        nargs="+",
        default=[],
        metavar="TOPIC=N",
        type=_topic_count,
        help="before playing, wait until TOPIC's publisher has N matched subscriptions "
        "(at most --wait-for-subscribers S, 30 s if unset; then an error)",
    )
    pl.add_argument(
        "-d",
        "--delay",
        type=_non_negative,
        default=0.0,
        metavar="S",
        help="sleep S seconds before playing (as ros2 bag play --delay; default 0)",
    )

    i = sub.add_parser("info", help="what ros2 bag info shows")
    i.add_argument("bag", help="bag directory (metadata.yaml and .mcap files) or one .mcap file")
    i.add_argument("-s", "--storage", default="mcap", choices=("mcap",), help="storage plugin (only mcap)")
    i.add_argument("-t", "--topic-name", action="store_true", help="only the topic names, one per line")
    i.add_argument("-v", "--verbose", action="store_true", help="services with request and response counts")
    i.add_argument(
        "--sort", choices=("name", "type", "count"), default="name", help="order of the topics (default: name)"
    )

    rv = sub.add_parser("recover", help="rebuild index and metadata.yaml of a bag whose recorder was killed")
    rv.add_argument("bag", help="bag directory whose recorder was killed")
    rv.add_argument("-o", "--output", metavar="DIR", help="write the recovered bag here instead of in place")
    rv.add_argument("--force", action="store_true", help="overwrite an existing bag in the -o directory")

    a = sub.add_parser("analyze", help="run the estimator offline over a bag")
    a.add_argument("bag", help="bag directory or .mcap file")
    a.add_argument(
        "--out",
        metavar="DIR",
        help="output directory (estimate.csv, estimate.png, summary.txt; default: <bag>_analysis next to the bag)",
    )
    a.add_argument("--force", action="store_true", help="overwrite the outputs of an earlier analysis in DIR")

    fl = sub.add_parser("fleet", help="low-adhesion events of many bags, analysed in parallel (CONTRACT section 8)")
    fl.add_argument("bags", nargs="+", metavar="BAG_OR_DIR", help="bags, or directories to search for bags")
    fl.add_argument("--out", required=True, metavar="DIR", help="output directory (events.csv, bags.csv, ...)")
    fl.add_argument("--workers", type=_positive_int, metavar="N", help="local worker processes (default: cores)")
    fl.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, tcp://HOST:PORT")
    fl.add_argument("--force", action="store_true", help="write into an existing non-empty directory")
    return p


def _handler(command: str) -> Callable[[argparse.Namespace], int]:
    module, func = COMMANDS[command].split(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:
            raise WheelrailError(f"'{command}' is not available in this build") from None
        raise
    handler: Callable[[argparse.Namespace], int] = getattr(mod, func)
    return handler


#: Subcommands that hand their arguments (names, paths) to ROS 2, whose strings must be UTF-8.
ROS_COMMANDS = frozenset({"run", "echo", "record", "play"})


def _non_utf8(argv: Sequence[str]) -> str | None:
    """The first argument that cannot be encoded as UTF-8 (a non-UTF-8 file name), if any."""
    for arg in argv:
        try:
            arg.encode("utf-8")
        except UnicodeEncodeError:
            return arg
    return None


#: Subcommands whose process :func:`console` ends with ``os._exit`` once their outputs are
#: closed: the interpreter's teardown of numpy's, SciPy's and mcap's modules is ~30 ms of
#: ``analyze``'s ~0.7 s on a 10-minute bag and serves nothing (``docs/analyze.md``, "Third
#: round"). Other threads are joined, the registered exit functions run and the streams are
#: flushed first; under a profiler or tracer (``python -m cProfile``, a debugger) the process
#: ends normally, so that its report is written.
FAST_EXIT = frozenset({"analyze"})


def console() -> None:
    """The process entry (the ``wheelrail-monitor`` console script, ``python -m
    wheelrail_monitor``): :func:`main` on ``sys.argv``, then the process ends with its status."""
    argv = sys.argv[1:]
    rc = main(argv)
    if argv and argv[0] in FAST_EXIT and not _observed():
        _exit_now(rc)
    raise SystemExit(rc)


def _observed() -> bool:
    """A profiler, tracer or debugger watches this process (``sys.setprofile`` /
    ``sys.settrace``, or a ``sys.monitoring`` tool: Python 3.12's cProfile and coverage)."""
    monitoring = getattr(sys, "monitoring", None)
    tools = [monitoring.get_tool(i) for i in range(6)] if monitoring is not None else []
    return sys.getprofile() is not None or sys.gettrace() is not None or any(t is not None for t in tools)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return its exit status
    (usage errors and ``--help`` end in argparse's ``SystemExit``, as always)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    return _main(args, argv)


def _exit_now(rc: int) -> None:
    """End the process with ``rc`` without the interpreter's teardown: after joining the other
    (non-daemon) threads, the exit functions (logging's shutdown among them) and the streams'
    flush. A broken pipe at the flush is quiet, as everywhere in this command line."""
    import atexit
    import threading

    for t in threading.enumerate():
        if t is not threading.current_thread() and not t.daemon:
            t.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a reader that went away, a closed stream: nothing to say it on
            pass
    os._exit(rc)


def _main(args: argparse.Namespace, argv: Sequence[str]) -> int:
    try:
        bad = _non_utf8(argv) if args.command in ROS_COMMANDS else None
        if bad is not None:
            raise WheelrailError(f"argument {bad!r} is not valid UTF-8 (ROS 2 names and paths must be UTF-8)")
        return int(_handler(args.command)(args) or 0)
    except WheelrailError as exc:
        sys.stderr.write(f"{PROG} {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # Output piped into `head` or similar: stop quietly, as command-line tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
