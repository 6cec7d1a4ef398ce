"""The one adhesion plot: estimate (and more lines) against the truth over time, as a PNG.

Drawn on matplotlib's Agg canvas (a :class:`~matplotlib.figure.Figure`, no pyplot state), used
by ``run --record`` (``DIR.png``), ``analyze`` and the results report (``docs/results.md``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import matplotlib
import numpy as np
import PIL.Image
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

__all__ = ["Curve", "plot_adhesion", "AdhesionPlot", "envelope", "MAX_POINTS", "BAND_COLORS", "GREY_BANDS"]

#: Above this many samples a line is drawn as a min/max envelope (nothing finer than a pixel
#: column is visible anyway, and a 1 h bag plots in 0.4 s instead of 1.5 s).
MAX_POINTS = 4000
#: Alternating fill colours of the segment bands (``analyze``).
BAND_COLORS = ("#dde8f5", "#f5e8d5")
#: Grey segment bands (``run``).
GREY_BANDS = ("0.85", "0.92")
#: Segments are labelled only up to this many (a long bag has hundreds).
MAX_LABELS = 30

_ESTIMATE_STYLE: Mapping[str, Any] = {"label": "estimate", "color": "C0", "lw": 1.2, "zorder": 4}
_TRUTH_STYLE: Mapping[str, Any] = {"label": "truth", "color": "k", "lw": 1.2, "zorder": 2}


@dataclass(frozen=True)
class Curve:
    """One more line of :func:`plot_adhesion` (a live estimate, the torque ratio, a lower bound).

    Attributes
    ----------
    y : array_like, shape (n,)
        Values, in the unit of the estimate (a fraction; scaled with it by ``percent``).
    t : array_like, shape (n,), optional
        Its own times [s]; default: the plot's ``t``.
    step : bool
        Draw as a step function (value held until the next sample).
    style : mapping
        Keywords of :meth:`matplotlib.axes.Axes.plot` (``label``, ``color``, ``lw``, ``ls``,
        ``alpha``, ``zorder``, ...).
    """

    y: ArrayLike
    t: ArrayLike | None = None
    step: bool = False
    style: Mapping[str, Any] = field(default_factory=dict)


def envelope(
    t: NDArray[np.float64], y: NDArray[np.float64], buckets: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Min and max of ``y`` per bucket of consecutive samples, as one line.

    Parameters
    ----------
    t, y : ndarray, shape (n,)
        Times [s] and values.
    buckets : int
        Number of buckets (at most ``n``).

    Returns
    -------
    t, y : ndarray, shape (2 * buckets,)
        The line through (start, min), (start, max) of every bucket. NaNs are ignored; an
        all-NaN bucket gives NaN (a gap).
    """
    starts = np.unique(np.linspace(0, len(t), buckets, endpoint=False).astype(np.int64))
    lo = np.fmin.reduceat(y, starts)
    hi = np.fmax.reduceat(y, starts)
    return np.repeat(t[starts], 2), np.column_stack([lo, hi]).reshape(-1)


def plot_adhesion(
    path: str | os.PathLike[str],
    t: ArrayLike,
    estimate: ArrayLike | None,
    *,
    valid: ArrayLike | None = None,
    truth: ArrayLike | None = None,
    truth_t: ArrayLike | None = None,
    truth_step: bool = True,
    extra: Sequence[Curve] = (),
    segments: Sequence[tuple[float, float, str]] = (),
    marks: Sequence[tuple[float, float]] = (),
    mark_label: str = "at the limit",
    segment_style: Literal["bands", "lines"] = "bands",
    band_colors: tuple[str, str] = BAND_COLORS,
    percent: bool = False,
    ylim: tuple[float | None, float | None] = (0.0, None),
    xlim: tuple[float | None, float | None] | None = None,
    title: str | None = None,
    xlabel: str = "time [s]",
    ylabel: str | None = None,
    estimate_style: Mapping[str, Any] | None = None,
    truth_style: Mapping[str, Any] | None = None,
    figsize: tuple[float, float] = (9.0, 3.6),
    dpi: float = 100.0,
    fontsize: float = 8.0,
    margins: tuple[float, float, float, float] | None = None,
    max_points: int = MAX_POINTS,
    overwrite: bool = True,
    compress_level: int | None = None,
) -> None:
    """Write a PNG of the adhesion estimate against the truth over time.

    Lines are drawn in this order (the legend's): truth, estimate, then ``extra``; which one
    lies on top is the ``zorder`` of its style (truth 2, estimate 4 by default). A line longer
    than ``max_points`` is drawn as its :func:`envelope`.

    Parameters
    ----------
    path : path-like
        The PNG to write.
    t : array_like, shape (n,)
        Times of the estimates [s] (simulated time or stamps).
    estimate : array_like, shape (n,), or None
        Adhesion estimate (fraction, 0.3 = 30 %); None draws no estimate.
    valid : array_like of bool, shape (n,), optional
        Where the estimate is valid; the others are not drawn (gaps).
    truth : array_like, shape (m,), optional
        True adhesion (fraction), at ``truth_t`` (default: at ``t``, then ``m == n``).
    truth_t : array_like, shape (m,), optional
        Times of ``truth`` [s] when it has its own (truth messages, segment starts).
    truth_step : bool
        Draw the truth as a step function (held until its next value; default) or as a line.
    extra : sequence of Curve
        More lines (a live estimate, the torque ratio ``T/(W r0)``, a lower bound).
    segments : sequence of (start, end, label)
        Rail-condition segments [s]; ``label`` may be empty. Labelled when at most 30.
    marks : sequence of (start, end)
        Stretches [s] marked by a strip along the bottom of the axes (the at-limit state),
        listed in the legend as ``mark_label``.
    mark_label : str
        Legend entry of the marks.
    segment_style : {"bands", "lines"}
        ``"bands"``: each segment shaded, labels at the top; ``"lines"``: a thin grey line
        at each segment's start, labels at the bottom.
    band_colors : (str, str)
        Alternating fill colours of the bands (:data:`BAND_COLORS`, :data:`GREY_BANDS`).
    percent : bool
        Draw every line in per cent (values times 100) instead of as a fraction.
    ylim, xlim : (float or None, float or None)
        Axis limits (None: automatic). Default y from 0, x automatic.
    title : str, optional
        Title (fontsize 9).
    xlabel, ylabel : str
        Axis labels; ``ylabel`` defaults to ``adhesion [%]`` or ``adhesion [-]``.
    estimate_style, truth_style : mapping, optional
        Keywords of :meth:`matplotlib.axes.Axes.plot` over the defaults (estimate: ``C0``, lw
        1.2, label "estimate"; truth: black, lw 1.2, label "truth").
    figsize : (float, float)
        Figure size [inch].
    dpi : float
        Pixels per inch of the PNG.
    fontsize : float
        Legend and segment label size [pt].
    margins : (left, right, bottom, top), optional
        Fixed subplot margins (figure fractions); default: a tight layout (costs one more draw).
    max_points : int
        Longer lines are drawn as a min/max envelope of ``max_points // 2`` buckets.
    overwrite : bool
        If False, an existing ``path`` is not replaced: :class:`FileExistsError`.
    compress_level : int, optional
        zlib level of the PNG, 0-9 (None: Pillow's default, 6; 1 writes it in ~2/3 of the
        time, ~20 % larger, the same pixels).

    Raises
    ------
    OSError
        ``path`` cannot be written (:class:`FileExistsError` with ``overwrite=False``); the
        caller turns it into its own error.
    """
    AdhesionPlot(
        percent=percent, xlabel=xlabel, ylabel=ylabel, figsize=figsize, dpi=dpi, fontsize=fontsize, margins=margins
    ).draw(
        path,
        t,
        estimate,
        valid=valid,
        truth=truth,
        truth_t=truth_t,
        truth_step=truth_step,
        extra=extra,
        segments=segments,
        marks=marks,
        mark_label=mark_label,
        segment_style=segment_style,
        band_colors=band_colors,
        ylim=ylim,
        xlim=xlim,
        title=title,
        estimate_style=estimate_style,
        truth_style=truth_style,
        max_points=max_points,
        overwrite=overwrite,
        compress_level=compress_level,
    )


class AdhesionPlot:
    """The figure of :func:`plot_adhesion` before its data: figure, Agg canvas, axes, margins,
    axis labels and grid, and after :meth:`warm` the tick artists, so that a process waiting
    for the data can build it ahead (the ``analyze`` plot child, ``docs/analyze.md``). The PNG
    is the same as :func:`plot_adhesion`'s with the same arguments. Draws once (:meth:`draw`).

    Parameters
    ----------
    percent, xlabel, ylabel, figsize, dpi, fontsize, margins
        As in :func:`plot_adhesion`.
    """

    def __init__(
        self,
        *,
        percent: bool = False,
        xlabel: str = "time [s]",
        ylabel: str | None = None,
        figsize: tuple[float, float] = (9.0, 3.6),
        dpi: float = 100.0,
        fontsize: float = 8.0,
        margins: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.percent = percent
        self.dpi = dpi
        self.fontsize = fontsize
        self._tight = margins is None
        self._drawn = False
        self.fig = Figure(figsize=figsize, dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = ax = self.fig.add_subplot()
        if margins is not None:
            left, right, bottom, top = margins
            self.fig.subplots_adjust(left=left, right=right, bottom=bottom, top=top)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel if ylabel is not None else ("adhesion [%]" if percent else "adhesion [-]"))
        ax.grid(alpha=0.3)

    def warm(self, ticks: int = 12) -> None:
        """Do now what the first draw would do before it needs the data: make ``ticks`` tick
        artists per axis (a draw takes the ones it needs; making them is a fifth of drawing this
        figure), lay out the axis labels (the font loaded) and load Pillow's image plugins (which
        its first ``save`` imports)."""
        self.ax.xaxis.get_major_ticks(ticks)
        self.ax.yaxis.get_major_ticks(ticks)
        renderer = self.canvas.get_renderer()
        self.ax.xaxis.label.get_window_extent(renderer)
        self.ax.yaxis.label.get_window_extent(renderer)
        PIL.Image.preinit()

    def draw(
        self,
        path: str | os.PathLike[str],
        t: ArrayLike,
        estimate: ArrayLike | None,
        *,
        valid: ArrayLike | None = None,
        truth: ArrayLike | None = None,
        truth_t: ArrayLike | None = None,
        truth_step: bool = True,
        extra: Sequence[Curve] = (),
        segments: Sequence[tuple[float, float, str]] = (),
        marks: Sequence[tuple[float, float]] = (),
        mark_label: str = "at the limit",
        segment_style: Literal["bands", "lines"] = "bands",
        band_colors: tuple[str, str] = BAND_COLORS,
        ylim: tuple[float | None, float | None] = (0.0, None),
        xlim: tuple[float | None, float | None] | None = None,
        title: str | None = None,
        estimate_style: Mapping[str, Any] | None = None,
        truth_style: Mapping[str, Any] | None = None,
        max_points: int = MAX_POINTS,
        overwrite: bool = True,
        compress_level: int | None = None,
    ) -> None:
        """Draw the data and write the PNG: the keywords of :func:`plot_adhesion`.

        Raises
        ------
        OSError
            ``path`` cannot be written (:class:`FileExistsError` with ``overwrite=False``).
        RuntimeError
            Called a second time.
        """
        if self._drawn:
            raise RuntimeError("an AdhesionPlot draws once")
        self._drawn = True
        fig, ax, fontsize = self.fig, self.ax, self.fontsize
        scale = 100.0 if self.percent else 1.0
        tt = np.asarray(t, dtype=np.float64)

        def line(x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            y = scale * y
            return envelope(x, y, max_points // 2) if len(x) > max_points else (x, y)

        labelled = len(segments) <= MAX_LABELS
        xaxis = ax.get_xaxis_transform()  # x in data, y over the whole axes (0..1)
        if segments and segment_style == "bands":
            bands = [[(a, 0.0), (b, 0.0), (b, 1.0), (a, 1.0)] for a, b, _ in segments]
            colors = [band_colors[i % 2] for i in range(len(bands))]
            ax.add_collection(PolyCollection(bands, facecolors=colors, linewidths=0, zorder=0, transform=xaxis))
        for a, _b, name in segments:
            if segment_style == "lines":
                ax.axvline(a, color="0.7", lw=0.6, zorder=1)
            if labelled and name:
                top_label = segment_style == "bands"
                ax.text(
                    a,
                    0.99 if top_label else 0.02,
                    f" {name}",
                    transform=xaxis,
                    va="top" if top_label else "bottom",
                    ha="left",
                    fontsize=fontsize,
                    color="k" if top_label else "0.3",
                )
        if marks:
            strips = [[(a, 0.0), (b, 0.0), (b, 0.03), (a, 0.03)] for a, b in marks]
            ax.add_collection(
                PolyCollection(
                    strips, facecolors="C3", alpha=0.7, linewidths=0, zorder=5, transform=xaxis, label=mark_label
                )
            )
        if truth is not None:
            tr = np.asarray(truth, dtype=np.float64)
            tr_t = tt if truth_t is None else np.asarray(truth_t, dtype=np.float64)
            style = {**_TRUTH_STYLE, **(truth_style or {})}
            if truth_step:
                ax.step(*line(tr_t, tr), where="post", **style)
            else:
                ax.plot(*line(tr_t, tr), **style)
        if estimate is not None:
            est = np.asarray(estimate, dtype=np.float64)
            if valid is not None:
                est = np.where(np.asarray(valid, dtype=bool), est, np.nan)
            ax.plot(*line(tt, est), **{**_ESTIMATE_STYLE, **(estimate_style or {})})
        for c in extra:
            ct = tt if c.t is None else np.asarray(c.t, dtype=np.float64)
            if c.step:
                ax.step(*line(ct, np.asarray(c.y, dtype=np.float64)), where="post", **c.style)
            else:
                ax.plot(*line(ct, np.asarray(c.y, dtype=np.float64)), **c.style)
        ax.set_ylim(*ylim)
        if xlim is not None:
            ax.set_xlim(*xlim)
        if title:
            # placed where matplotlib's automatic title layout would put it when nothing can push it
            # up (its check, a layout of the y tick labels, costs a fifth of the draw)
            auto = matplotlib.rcParams["axes.titley"] is None
            ax.set_title(title, fontsize=9, y=1.0 if auto and _title_stays(ax) else None)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=fontsize)
        if self._tight:
            fig.tight_layout()
        pil = None if compress_level is None else {"compress_level": compress_level}
        with open(path, "wb" if overwrite else "xb") as fh:
            fig.savefig(fh, format="png", dpi=self.dpi, pil_kwargs=pil)


def _title_stays(ax: Axes) -> bool:
    """Whether matplotlib's automatic title position of ``ax`` (one axes, no twins) is the
    default one, y = 1: its x axis has ticks and label at the bottom, and its y axis shows no
    offset text (``1e-5``, ``+1.2``) that the title could overlap (the view limits are final)."""
    if ax.xaxis.get_ticks_position() in ("top", "unknown") or ax.xaxis.get_label_position() == "top":
        return False
    fmt = ax.yaxis.get_major_formatter()
    if not ax.yaxis.offsetText.get_visible():
        return True
    fmt.set_locs(list(ax.yaxis.get_majorticklocs()))
    return not fmt.get_offset()
