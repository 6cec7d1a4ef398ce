"""``fleet BAG_OR_DIR... --out DIR [--workers N] [--scheduler ADDRESS] [--force]``: where the
rail is slippery, from many bags (CONTRACT section 8).

Finds the bags (:mod:`.discover`), analyses each on a Dask distributed cluster with
``analyze``'s own reading and estimator (:mod:`.work`), finds the low-adhesion events
(:mod:`.events`, positions from :mod:`.gnss`) and writes ``events.csv``, ``bags.csv``,
``events.geojson`` and ``events.png`` (:mod:`.output`). Docs: ``docs/analyze.md`` ("Fleet").
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from wheelrail_monitor.app.fleet.discover import find_bags
from wheelrail_monitor.app.fleet.events import MERGE_GAP, MIN_DURATION, Event
from wheelrail_monitor.app.fleet.output import (
    BAGS_NAME,
    EVENTS_NAME,
    GEOJSON_NAME,
    OUTPUT_NAMES,
    PLOT_MODULE,
    PLOT_NAME,
    plot_events,
    write_bags_csv,
    write_events_csv,
    write_geojson,
)
from wheelrail_monitor.app.fleet.work import BagOutcome, analyse_bag, one_line, warm_up
from wheelrail_monitor.errors import BagError, ConfigError

__all__ = [
    "MIN_DURATION",
    "MERGE_GAP",
    "CONNECT_TIMEOUT",
    "Event",
    "BagOutcome",
    "FleetResult",
    "low_adhesion_threshold",
    "fleet",
    "cmd_fleet",
]

#: How long to wait for a ``--scheduler`` to answer, and then for it to have a worker [s].
CONNECT_TIMEOUT: float = 5.0
#: The environment every worker process gets (and this one, before it starts any).
WORKER_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
#: Dask settings of the local cluster: no statistical profiler in the workers (it samples every
#: thread's stack every 10 ms and took 15 % of a worker's CPU per bag: 0.50 -> 0.43 s, measured on
#: 8 bench bags of 10 min; a cluster given with ``--scheduler`` keeps its own settings).
LOCAL_DASK_CONFIG = {"distributed.worker.profile.enabled": False}


@dataclass(frozen=True)
class FleetResult:
    """What :func:`fleet` did.

    Attributes
    ----------
    out_dir : Path
        Output directory.
    events_path, bags_path, geojson_path, plot_path : Path
        The files written.
    bags : tuple of BagOutcome
        Per bag, in the order found.
    threshold : float
        Low-adhesion threshold used [fraction].
    workers : int
        Worker processes (threads) the work ran on.
    seconds : float
        Wall time of the whole run [s]; ``compute_seconds`` of the part from the first bag
        submitted to the last result back (no cluster start-up, no output files).
    compute_seconds : float
        See ``seconds``.
    timings : dict
        Wall time per phase [s]: ``find`` (bags, output directory), ``cluster`` (start or
        connect), ``warm_up``, ``compute``, ``close`` (of the cluster or the connection),
        ``outputs`` (the four files).
    """

    out_dir: Path
    events_path: Path
    bags_path: Path
    geojson_path: Path
    plot_path: Path
    bags: tuple[BagOutcome, ...]
    threshold: float
    workers: int
    seconds: float
    compute_seconds: float
    timings: dict[str, float]

    @property
    def events(self) -> list[tuple[str, Event]]:
        """(bag, event) pairs, in the order of ``events.csv``."""
        return [(o.bag, e) for o in self.bags for e in o.events]

    @property
    def hours(self) -> float:
        """Hours of data read (bags that could be read)."""
        return sum(o.duration_s for o in self.bags if o.ok) / 3600.0


def low_adhesion_threshold() -> float:
    """``fis_estimator``'s ``low_adhesion_threshold`` in ``config/params.yaml`` [fraction]."""
    from wheelrail_monitor.app.run.params_files import default_values

    return float(default_values()["fis_estimator"]["low_adhesion_threshold"])


def _check_out(out: Path, force: bool) -> None:
    """The output directory: absent, empty, or (with ``force``) a directory; then created."""
    if out.exists() and not out.is_dir():
        raise BagError(f"{out}: exists and is not a directory")
    if out.is_dir() and not force and any(out.iterdir()):
        raise BagError(f"{out}: exists and is not empty (use --force to write into it)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BagError(f"{out}: cannot create ({exc.strerror})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise BagError(f"{out}: not writable")


def _bag_size(bag: Path) -> int:
    try:
        if bag.is_dir():
            return sum(f.stat().st_size for f in bag.glob("*.mcap"))
        return bag.stat().st_size
    except OSError:
        return 0


def _check_address(address: str) -> str:
    """``tcp://host:port`` (``host:port`` gets ``tcp://``); anything else is a one-line error."""
    addr = address if "://" in address else f"tcp://{address}"
    proto, _, rest = addr.partition("://")
    host, sep, port = rest.rpartition(":")
    if (
        proto not in ("tcp", "tls", "ws", "wss")
        or not sep
        or not host
        or not port.isdigit()
        or not 0 < int(port) < 65536
    ):
        raise ConfigError(f"--scheduler {address!r}: want tcp://HOST:PORT")
    return addr


@contextlib.contextmanager
def _client(workers: int | None, scheduler: str | None, timeout: float) -> Iterator[Any]:
    """A Dask client: of a new local cluster of ``workers`` processes on 127.0.0.1 (no
    dashboard), or of the running ``scheduler``."""
    os.environ.update(WORKER_ENV)  # inherited by every process started from here on
    from distributed import Client, LocalCluster

    if scheduler is not None:
        addr = _check_address(scheduler)
        try:
            client = Client(addr, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                f"--scheduler {scheduler}: no answer within {timeout:g} s ({type(exc).__name__})"
            ) from None
        try:
            try:
                client.wait_for_workers(1, timeout=timeout)
            except (OSError, TimeoutError):
                raise ConfigError(f"--scheduler {scheduler}: no worker joined within {timeout:g} s") from None
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    import dask

    with (
        dask.config.set(LOCAL_DASK_CONFIG),
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,  # no dashboard; the scheduler's health endpoint on a free loopback port:
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            silence_logs=logging.ERROR,
            env=dict(WORKER_ENV),
        ) as cluster,
        Client(cluster, set_as_default=False) as client,
    ):
        yield client


class _Progress:
    """``fleet: [####......] 3/16 bags, 1.50 h of data, 4 events`` on stderr: redrawn in place
    on a terminal, one line per bag otherwise."""

    def __init__(self, total: int, stream: IO[str]) -> None:
        self.total, self.stream = total, stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.done = self.events = self.unreadable = 0
        self.hours = 0.0

    def __call__(self, o: BagOutcome) -> None:
        self.done += 1
        if o.ok:
            self.hours += o.duration_s / 3600.0
            self.events += len(o.events)
        else:
            self.unreadable += 1
        bad = f", {self.unreadable} unreadable" if self.unreadable else ""
        text = f"{self.done}/{self.total} bags, {self.hours:.2f} h of data, {self.events} events{bad}"
        if self.tty:
            filled = int(20 * self.done / max(1, self.total))
            self.stream.write(f"\rfleet: [{'#' * filled}{'.' * (20 - filled)}] {text}")
            if self.done == self.total:
                self.stream.write("\n")
        else:
            self.stream.write(f"fleet: {text} ({o.bag}: {o.status})\n")
        self.stream.flush()


def fleet(
    paths: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    timeout: float = CONNECT_TIMEOUT,
    stream: IO[str] | None = None,
    progress_stream: IO[str] | None = None,
) -> FleetResult:
    """Analyse every bag under ``paths`` in parallel; write the fleet's events and bags tables.

    Parameters
    ----------
    paths : sequence of path
        Bags (directories, ``.mcap`` files) and directories to search for bags.
    out : path
        Output directory (created; an existing non-empty one needs ``force``).
    workers : int, optional, keyword-only
        Local worker processes (default: the machine's cores); not with ``scheduler``.
    scheduler : str, optional, keyword-only
        Address of a running Dask scheduler (``tcp://HOST:PORT``) whose workers do the work.
    force : bool, keyword-only
        Write into an existing non-empty directory (replacing the four outputs).
    timeout : float, keyword-only
        Seconds to wait for the scheduler to answer and then to have a worker [s].
    stream, progress_stream : text file, optional, keyword-only
        Where the summary (default stdout) and the progress (default stderr) go.

    Returns
    -------
    FleetResult

    Raises
    ------
    BagError
        An argument that does not exist, no bag found, an unusable output directory.
    ConfigError
        ``workers`` with ``scheduler``, a malformed scheduler address, a scheduler that does
        not answer or has no worker within ``timeout``.
    """
    c0 = time.perf_counter()
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers and --scheduler: the workers are the scheduler's (give one of them)")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be >= 1")
    bags = find_bags(paths)
    if not bags:
        raise BagError("no bags found under " + ", ".join(str(p) for p in paths))
    if scheduler is not None:
        _check_address(scheduler)
    out_dir = Path(out)
    _check_out(out_dir, force)
    threshold = low_adhesion_threshold()
    names = [str(b) for b in bags]
    results: dict[str, BagOutcome] = {}
    bar = _Progress(len(bags), progress_stream or sys.stderr)
    timings = {"find": time.perf_counter() - c0}
    with _client(workers, scheduler, timeout) as client:
        from distributed import as_completed

        n_workers = sum(client.nthreads().values())
        c1 = time.perf_counter()
        timings["cluster"] = c1 - c0 - timings["find"]
        client.run(warm_up)  # the imports every worker needs, before the clock of the bags starts
        # matplotlib for events.png meanwhile (this process only waits for the workers)
        threading.Thread(target=importlib.import_module, args=(PLOT_MODULE,), daemon=True).start()
        c1, timings["warm_up"] = time.perf_counter(), time.perf_counter() - c1
        # Largest first: the long bags do not end up alone at the end.
        order = sorted(range(len(bags)), key=lambda i: -_bag_size(bags[i]))
        futures: dict[Any, int] = {}
        for i in order:
            key = f"fleet-{i}-{Path(names[i]).name}"
            futures[client.submit(analyse_bag, names[i], threshold, pure=False, key=key)] = i
        for fut in as_completed(list(futures), loop=client.loop):
            bag = names[futures[fut]]
            try:
                o = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker that died on this bag: its row
                o = BagOutcome(bag=bag, status="worker failed: " + one_line(bag, exc))
            results[bag] = o
            bar(o)
        c2 = time.perf_counter()
        timings["compute"] = c2 - c1
    c3 = time.perf_counter()
    timings["close"] = c3 - c2
    outcomes = tuple(results[n] for n in names)
    paths_out = {name: out_dir / name for name in OUTPUT_NAMES}
    write_bags_csv(paths_out[BAGS_NAME], outcomes, force=True)
    n_ev = write_events_csv(paths_out[EVENTS_NAME], outcomes, force=True)
    write_geojson(paths_out[GEOJSON_NAME], outcomes, force=True)
    plot_events(paths_out[PLOT_NAME], outcomes, threshold, force=True)
    timings["outputs"] = time.perf_counter() - c3
    res = FleetResult(
        out_dir=out_dir,
        events_path=paths_out[EVENTS_NAME],
        bags_path=paths_out[BAGS_NAME],
        geojson_path=paths_out[GEOJSON_NAME],
        plot_path=paths_out[PLOT_NAME],
        bags=outcomes,
        threshold=threshold,
        workers=n_workers,
        seconds=time.perf_counter() - c0,
        compute_seconds=c2 - c1,
        timings=timings,
    )
    bad = sum(not o.ok for o in outcomes)
    print(
        f"fleet: {len(outcomes)} bags ({bad} unreadable), {res.hours:.2f} h of data, {n_ev} events "
        f"(estimate < {threshold:g} for >= {MIN_DURATION:g} s) on {n_workers} workers in {res.seconds:.1f} s\n"
        f"wrote: {', '.join(str(p) for p in paths_out.values())}",
        file=stream or sys.stdout,
        flush=True,
    )
    return res


def cmd_fleet(args: argparse.Namespace) -> int:
    """``wheelrail-monitor fleet BAG_OR_DIR... --out DIR [--workers N] [--scheduler ADDRESS] [--force]``."""
    fleet(args.bags, args.out, workers=args.workers, scheduler=args.scheduler, force=bool(args.force))
    return 0
