"""Per-segment statistics of an adhesion estimate against the truth: settling time and steady error.

One definition for ``run``, ``analyze``, the results report and the tests. A *segment* is a
time span of one rail condition (a scenario segment, or a run of constant truth); within it the
estimate has *settled* at the first instant from which ``|estimate - truth| <= tol`` (default
:data:`SETTLE_TOL`, absolute adhesion) holds at every instant to the segment's end. A NaN
estimate (invalid, withheld) counts as outside. Statistics after settling are over those
instants. See ``docs/estimator.md``.

An estimator that publishes only when it can stand behind the number (the at-limit estimator,
``docs/estimator.md`` section 7) is scored where it published (:func:`published_stats`): how many
estimates, how far off the worst and on average, and the share of the output instants they cover.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

__all__ = [
    "SETTLE_TOL",
    "SegmentStats",
    "segment_stats",
    "PublishedStats",
    "published_stats",
    "settling_time",
    "truth_segments",
]

#: Settling band [adhesion fraction]: the estimate stays within this of the truth.
SETTLE_TOL: Final = 0.02


def _settled_from(estimate: NDArray[np.float64], truth: NDArray[np.float64], tol: float) -> int:
    """First index from which ``|estimate - truth| <= tol`` to the end; -1 if the last one is outside."""
    ok = np.abs(estimate - truth) <= tol
    if len(ok) == 0 or not ok[-1]:
        return -1
    bad = np.flatnonzero(~ok)
    return 0 if len(bad) == 0 else int(bad[-1]) + 1


def _settling(tt: NDArray[np.float64], k: int, start: float) -> float:
    """Settling time [s] of instants ``tt`` settled from index ``k`` (see :func:`_settled_from`)."""
    if k < 0:
        return math.inf
    return float(tt[k] - start) if k > 0 else max(0.0, float(tt[0] - start))


def settling_time(
    t: npt.ArrayLike,
    estimate: npt.ArrayLike,
    truth: npt.ArrayLike,
    *,
    tol: float = SETTLE_TOL,
    start: float = 0.0,
    end: float | None = None,
) -> float:
    """Time from ``start`` until the estimate stays within ``tol`` of the truth up to ``end``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Estimate instants [s], ascending.
    estimate, truth : array_like, shape (N,)
        Estimated and true adhesion (fraction) at ``t``; a NaN estimate counts as outside.
    tol : float, keyword-only
        Settling band (absolute adhesion).
    start, end : float, keyword-only
        The span ``[start, end)`` [s] considered (``end`` None: to the last instant).

    Returns
    -------
    float
        [s]; ``inf`` if the last instant in the span is outside the band (or there is none),
        and ``max(0, t_first - start)`` if every instant is inside.
    """
    ta = np.asarray(t, dtype=float)
    sel = (ta >= start) & (ta < (math.inf if end is None else end))
    tt = ta[sel]
    k = _settled_from(np.asarray(estimate, dtype=float)[sel], np.asarray(truth, dtype=float)[sel], tol)
    return _settling(tt, k, start)


@dataclass(frozen=True, slots=True)
class SegmentStats:
    """Statistics of one segment.

    Attributes
    ----------
    start, end : float
        The segment ``[start, end)`` [s], as given.
    name : str
        Its name as given (rail condition, curve).
    truth : float
        The truth at its first instant (NaN if it has none).
    samples : int
        Estimate instants in the segment.
    estimates : int
        Of them, those with a finite estimate.
    settling_time : float
        [s] from ``start`` (see :func:`settling_time`); ``inf``: never settled.
    settled : int
        Instants from settling to the end of the segment (0 if never settled).
    steady_error : float
        Mean ``|estimate - truth|`` over the settled instants (NaN if never settled).
    max_error : float
        Largest ``|estimate - truth|`` over them (NaN if never settled).
    steady_mean : float
        Mean estimate over them (NaN if never settled).
    """

    start: float
    end: float
    name: str
    truth: float
    samples: int
    estimates: int
    settling_time: float
    settled: int
    steady_error: float
    max_error: float
    steady_mean: float


def segment_stats(
    t: npt.ArrayLike,
    estimate: npt.ArrayLike,
    truth: npt.ArrayLike,
    bounds: Iterable[tuple[float, float, str]],
    *,
    tol: float = SETTLE_TOL,
) -> tuple[SegmentStats, ...]:
    """Settling time and steady error of the estimate per segment.

    Parameters
    ----------
    t : array_like, shape (N,)
        Estimate instants [s], ascending.
    estimate : array_like, shape (N,)
        Estimated adhesion (fraction); NaN where invalid (counts as outside the band).
    truth : array_like, shape (N,)
        True adhesion (fraction) at ``t``; NaN: the instant is not scored (left out).
    bounds : iterable of (start, end, name)
        The segments ``[start, end)`` [s], e.g. :meth:`Scenario.segment_bounds
        <wheelrail_monitor.plant.scenario.Scenario.segment_bounds>` or from
        :func:`truth_segments`.
    tol : float, keyword-only
        Settling band (absolute adhesion).

    Returns
    -------
    tuple of SegmentStats
        One per segment, in the order of ``bounds``.
    """
    ta = np.asarray(t, dtype=float)
    ea = np.asarray(estimate, dtype=float)
    ra = np.asarray(truth, dtype=float)
    out = []
    for a, b, name in bounds:
        sel = (ta >= a) & (ta < b) & np.isfinite(ra)
        tt, et, rt = ta[sel], ea[sel], ra[sel]
        k = _settled_from(et, rt, tol)
        if k >= 0:
            err = np.abs(et[k:] - rt[k:])
            steady, worst, mean = float(np.mean(err)), float(np.max(err)), float(np.mean(et[k:]))
        else:
            steady = worst = mean = math.nan
        out.append(
            SegmentStats(
                start=float(a),
                end=float(b),
                name=name,
                truth=float(rt[0]) if len(rt) else math.nan,
                samples=len(tt),
                estimates=int(np.sum(np.isfinite(et))),
                settling_time=_settling(tt, k, a),
                settled=len(tt) - k if k >= 0 else 0,
                steady_error=steady,
                max_error=worst,
                steady_mean=mean,
            )
        )
    return tuple(out)


@dataclass(frozen=True, slots=True)
class PublishedStats:
    """The estimates published in one segment, scored there only.

    Attributes
    ----------
    start, end : float
        The segment ``[start, end)`` [s], as given.
    name : str
        Its name as given.
    truth : float
        The truth at its first output instant (NaN if it has none).
    outputs : int
        Output instants in the segment (published or withheld).
    published : int
        Of them, those with a published (finite) estimate.
    coverage : float
        ``published / outputs`` [-] (NaN without outputs).
    max_error : float
        Largest ``|estimate - truth|`` over the published estimates (NaN if none).
    mean_error : float
        Mean ``|estimate - truth|`` over them (NaN if none).
    """

    start: float
    end: float
    name: str
    truth: float
    outputs: int
    published: int
    coverage: float
    max_error: float
    mean_error: float


def published_stats(
    t: npt.ArrayLike,
    estimate: npt.ArrayLike,
    truth: npt.ArrayLike,
    bounds: Iterable[tuple[float, float, str]],
    *,
    output_rate: float | None = None,
) -> tuple[PublishedStats, ...]:
    """Per segment: the published estimates' count, coverage and error against the truth.

    Parameters
    ----------
    t : array_like, shape (N,)
        Output instants [s], ascending: every one (``estimate`` NaN where withheld), or only the
        published ones with ``output_rate`` given.
    estimate : array_like, shape (N,)
        Estimated adhesion (fraction); NaN where withheld (not scored).
    truth : array_like, shape (N,)
        True adhesion (fraction) at ``t``; NaN: the instant's error is not scored (it still
        counts as published and for the coverage).
    bounds : iterable of (start, end, name)
        The segments ``[start, end)`` [s] (as for :func:`segment_stats`).
    output_rate : float, keyword-only
        The estimator's output rate [Hz]: the output instants of a segment are then counted as
        ``round((end - start) * output_rate)`` instead of from ``t``.

    Returns
    -------
    tuple of PublishedStats
        One per segment, in the order of ``bounds``.
    """
    ta = np.asarray(t, dtype=float)
    ea = np.asarray(estimate, dtype=float)
    ra = np.asarray(truth, dtype=float)
    out = []
    for a, b, name in bounds:
        sel = (ta >= a) & (ta < b)
        et, rt = ea[sel], ra[sel]
        pub = np.isfinite(et)
        n_out = int(round((b - a) * output_rate)) if output_rate is not None else len(et)
        scored = pub & np.isfinite(rt)
        err = np.abs(et[scored] - rt[scored])
        n_pub = int(pub.sum())
        known = rt[np.isfinite(rt)]
        out.append(
            PublishedStats(
                start=float(a),
                end=float(b),
                name=name,
                truth=float(known[0]) if len(known) else math.nan,
                outputs=n_out,
                published=n_pub,
                coverage=n_pub / n_out if n_out > 0 else math.nan,
                max_error=float(err.max()) if len(err) else math.nan,
                mean_error=float(err.mean()) if len(err) else math.nan,
            )
        )
    return tuple(out)


def truth_segments(
    truth_t: npt.ArrayLike, truth_v: npt.ArrayLike, *, start: float, end: float
) -> list[tuple[float, float, float]]:
    """The runs of constant truth of a truth series, as segments.

    Parameters
    ----------
    truth_t, truth_v : array_like, shape (K,)
        Stamps [s] (ascending) and values of the truth messages.
    start, end : float, keyword-only
        Start of the first segment and end of the last [s] (e.g. the start and just past the
        end of the data); a segment begins at the stamp of each change of value.

    Returns
    -------
    list of (start, end, truth)
        Empty segments (``end <= start``) left out; empty without truth.
    """
    tt = np.asarray(truth_t, dtype=float)
    tv = np.asarray(truth_v, dtype=float)
    if len(tv) == 0:
        return []
    change = np.flatnonzero(tv[1:] != tv[:-1]) + 1
    starts = [float(start), *tt[change].tolist()]
    values = [float(tv[0]), *tv[change].tolist()]
    ends = [*starts[1:], float(end)]
    return [(a, b, v) for a, b, v in zip(starts, ends, values, strict=True) if b > a]
