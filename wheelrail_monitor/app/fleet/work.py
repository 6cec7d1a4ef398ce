"""One bag's share of a fleet run, as a worker runs it: ``analyze``'s reading and estimator
(:func:`~wheelrail_monitor.app.analyze.load_bag_arrays` and its estimation over the gap-free
runs, and the at-limit estimator for the at-limit state of each event), then the events
(:mod:`.events`) and the GNSS track (:mod:`.gnss`).

Runs in Dask worker processes: no ROS is started (and should anything load rclpy, DDS stays
on this host). See ``docs/analyze.md`` ("Fleet").
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from wheelrail_monitor.app.analyze import GAP_RESET, estimate_runs, load_bag_arrays
from wheelrail_monitor.app.analyze.limit_inputs import LimitReading
from wheelrail_monitor.app.analyze.limit_run import run_limit
from wheelrail_monitor.app.fleet.events import Event, Track, distance_along, find_events
from wheelrail_monitor.app.fleet.gnss import TrackReading
from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.errors import WheelrailError
from wheelrail_monitor.estimator.pipeline import EstimatorConfig

__all__ = ["ROUTE_POINTS", "BagOutcome", "analyse_bag", "one_line", "warm_up"]

#: At most this many (longitude, latitude) points of a bag's track are sent back for the map.
ROUTE_POINTS: int = 1000


@dataclass(frozen=True)
class BagOutcome:
    """What a worker found in one bag (small: sent back to the client).

    Attributes
    ----------
    bag : str
        The bag as found.
    status : str
        ``ok``, or the one-line reason it could not be read.
    duration_s : float
        IMU data span [s] (NaN if unreadable).
    distance_m : float
        Distance along the route over the bag [m] (NaN if unreadable).
    estimates : int
        Published estimates (of ``estimator``).
    estimator : str
        Whose estimates: ``limit`` (the at-limit estimator, the graph's default; the bag has
        wheel speeds) or ``fis`` (the paper's FIS path; a bag without wheel speeds); ``""`` if
        unreadable.
    events : tuple of Event
        The low-adhesion events.
    has_position : bool
        The bag has usable ``/gnss/fix`` fixes.
    route : tuple of (longitude, latitude)
        Its track, thinned to at most :data:`ROUTE_POINTS` [deg].
    seconds : float
        Wall time the worker spent on it [s].
    cpu_seconds : float
        CPU time (user + system) of the worker process meanwhile [s].
    worker : str
        Host and process that did it.
    """

    bag: str
    status: str
    duration_s: float = float("nan")
    distance_m: float = float("nan")
    estimates: int = 0
    estimator: str = ""
    events: tuple[Event, ...] = ()
    has_position: bool = False
    route: tuple[tuple[float, float], ...] = ()
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    worker: str = ""

    @property
    def ok(self) -> bool:
        """Whether the bag was read."""
        return self.status == "ok"


def one_line(bag: str, exc: BaseException) -> str:
    """The reason as one line, without the bag's own path in front (it is the row's ``bag``)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    for prefix in (bag, os.path.abspath(bag)):
        if text.startswith(prefix + ": "):
            text = text[len(prefix) + 2 :]
    if not isinstance(exc, WheelrailError):
        text = f"{type(exc).__name__}: {text}"
    return text


def _route(track: Track) -> tuple[tuple[float, float], ...]:
    step = max(1, -(-len(track) // ROUTE_POINTS))
    idx = np.r_[np.arange(0, len(track), step), len(track) - 1] if len(track) else np.zeros(0, np.int64)
    idx = np.unique(idx)
    return tuple(zip(track.longitude[idx].tolist(), track.latitude[idx].tolist(), strict=True))


def warm_up() -> int:
    """Load what the first bag would load (the estimator's lazy imports, its YAML files) by
    estimating 2 s of still data; run on every worker before the bags; returns the pid."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from wheelrail_monitor.estimator.pipeline import estimate_batch
    from wheelrail_monitor.plant.imu import ImuModel
    from wheelrail_monitor.plant.wheelset_params import load_params

    rate = 200.0
    t = np.arange(1, 401) / rate
    z = np.zeros_like(t)
    estimate_batch(load_params(), ImuModel(rate=rate), t, z, z, np.full_like(t, 30.0), z)
    return os.getpid()


def analyse_bag(bag: str, threshold: float) -> BagOutcome:
    """Analyse one bag as ``analyze`` does and find its low-adhesion events.

    Parameters
    ----------
    bag : str
        Bag directory or bare ``.mcap`` file.
    threshold : float
        Low-adhesion threshold [fraction] (``fis_estimator``'s ``low_adhesion_threshold``).

    Returns
    -------
    BagOutcome
        Never raises for a bad bag: its ``status`` says why (an unexpected error too, with
        its type), so one bag never ends the run.
    """
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before anything could load rclpy
    c0, p0 = time.perf_counter(), time.process_time()
    who = f"{os.uname().nodename}:{os.getpid()}"
    cfg = EstimatorConfig()
    try:
        with BagReader(bag) as reader:
            limit_reading, track_reading = LimitReading(reader), TrackReading(reader)
            # no read-ahead threads: the workers are the parallelism (one core each)
            a = load_bag_arrays(
                reader, output_rate=cfg.output_rate, also=[limit_reading, track_reading], read_threads=0
            )
            res, _gaps = estimate_runs(a, config=cfg)
            wheels, modes = limit_reading.result()
            track = track_reading.result()
            lim = run_limit(a, wheels, modes, gap_reset=GAP_RESET, output_rate=cfg.output_rate)
    except Exception as exc:  # noqa: BLE001 - every failure is this bag's row, never the run's end
        return BagOutcome(
            bag=bag,
            status=one_line(bag, exc),
            seconds=time.perf_counter() - c0,
            cpu_seconds=time.process_time() - p0,
            worker=who,
        )
    dist = distance_along(a.t, a.speed)
    # The published estimate (CONTRACT section 8) is what the graph's /adhesion/estimate carries
    # by default: the at-limit estimator's, wherever the bag has the wheel speeds it needs
    # (without the controller state it withholds, as live). Only a bag without wheel speeds (a
    # graph of the paper's era, a foreign bag) falls back to the FIS path (estimator: fis).
    at_limit = None
    if lim.batch is not None:
        estimator = "limit"
        cols = lim.at(res.t, cfg.output_rate)
        adhesion = cols["limit_estimate"]
        valid = np.isfinite(adhesion)
        at_limit = cols["at_limit"] > 0.5
    else:
        estimator, adhesion, valid = "fis", res.adhesion, res.valid
    usable = track if track is not None and len(track) else None
    events = find_events(
        res.t,
        adhesion,
        valid,
        threshold,
        period=1.0 / cfg.output_rate,
        distance=(a.t, dist),
        track=usable,
        at_limit=at_limit,
    )
    return BagOutcome(
        bag=bag,
        status="ok",
        duration_s=float(a.t[-1] - a.t[0]),
        distance_m=float(dist[-1]),
        estimates=int(np.count_nonzero(valid)),
        estimator=estimator,
        events=tuple(events),
        has_position=usable is not None,
        route=_route(usable) if usable is not None else (),
        seconds=time.perf_counter() - c0,
        cpu_seconds=time.process_time() - p0,
        worker=who,
    )
