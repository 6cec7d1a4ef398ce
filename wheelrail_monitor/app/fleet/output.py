"""``fleet``'s outputs: ``events.csv``, ``bags.csv`` (CONTRACT section 8), ``events.geojson``
and ``events.png`` (matplotlib Agg canvas, as :mod:`wheelrail_monitor.app.plots`).

Columns and formats: ``docs/analyze.md`` ("Fleet").
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from wheelrail_monitor.app.fleet.events import Event
from wheelrail_monitor.app.fleet.work import BagOutcome

__all__ = [
    "EVENTS_NAME",
    "BAGS_NAME",
    "GEOJSON_NAME",
    "PLOT_NAME",
    "PLOT_MODULE",
    "OUTPUT_NAMES",
    "EVENT_COLUMNS",
    "BAG_COLUMNS",
    "write_events_csv",
    "write_bags_csv",
    "write_geojson",
    "plot_events",
]

EVENTS_NAME = "events.csv"
BAGS_NAME = "bags.csv"
GEOJSON_NAME = "events.geojson"
PLOT_NAME = "events.png"
#: The module :func:`plot_events` draws with (imported when first needed).
PLOT_MODULE = "matplotlib.backends.backend_agg"
#: Every file ``fleet`` writes into its output directory.
OUTPUT_NAMES = (EVENTS_NAME, BAGS_NAME, GEOJSON_NAME, PLOT_NAME)

#: CONTRACT section 8, then ``at_limit`` (1/0; empty where the estimator does not say).
EVENT_COLUMNS = (
    "bag",
    "start_s",
    "end_s",
    "duration_s",
    "min_adhesion",
    "mean_adhesion",
    "distance_m",
    "latitude",
    "longitude",
    "at_limit",
)
#: CONTRACT section 8, then ``estimator`` (``limit`` or ``fis``: whose estimates the events are of).
BAG_COLUMNS = ("bag", "duration_s", "distance_m", "estimates", "events", "status", "estimator")


def _num(x: float | None, fmt: str) -> str:
    return "" if x is None or not math.isfinite(x) else format(x, fmt)


def event_row(bag: str, e: Event) -> dict[str, str]:
    """One ``events.csv`` row (strings, as written)."""
    return {
        "bag": bag,
        "start_s": _num(e.start_s, ".3f"),
        "end_s": _num(e.end_s, ".3f"),
        "duration_s": _num(e.duration_s, ".3f"),
        "min_adhesion": _num(e.min_adhesion, ".6g"),
        "mean_adhesion": _num(e.mean_adhesion, ".6g"),
        "distance_m": _num(e.distance_m, ".1f"),
        "latitude": _num(e.latitude, ".7f"),
        "longitude": _num(e.longitude, ".7f"),
        "at_limit": "" if e.at_limit is None else str(int(e.at_limit)),
    }


def _open(path: Path, force: bool) -> Any:
    return open(path, "w" if force else "x", newline="", encoding="utf-8")


def write_events_csv(path: Path, outcomes: Sequence[BagOutcome], *, force: bool) -> int:
    """Write ``events.csv`` (bags in the order given, events in time order); returns the rows."""
    n = 0
    with _open(path, force) as fh:
        w = csv.DictWriter(fh, EVENT_COLUMNS, lineterminator="\n")
        w.writeheader()
        for o in outcomes:
            for e in o.events:
                w.writerow(event_row(o.bag, e))
                n += 1
    return n


def write_bags_csv(path: Path, outcomes: Sequence[BagOutcome], *, force: bool) -> None:
    """Write ``bags.csv``: one row per bag; an unreadable bag has empty numbers and its reason."""
    with _open(path, force) as fh:
        w = csv.DictWriter(fh, BAG_COLUMNS, lineterminator="\n")
        w.writeheader()
        for o in outcomes:
            w.writerow(
                {
                    "bag": o.bag,
                    "duration_s": _num(o.duration_s, ".3f"),
                    "distance_m": _num(o.distance_m, ".1f"),
                    "estimates": str(o.estimates) if o.ok else "",
                    "events": str(len(o.events)) if o.ok else "",
                    "status": o.status,
                    "estimator": o.estimator,
                }
            )


def write_geojson(path: Path, outcomes: Sequence[BagOutcome], *, force: bool) -> int:
    """Write ``events.geojson``: one Feature per event with a position (a LineString from its
    start to its end where the fixes give two distinct points, else a Point at its start),
    with the ``events.csv`` fields as properties (numbers as numbers); returns the features."""
    feats: list[dict[str, Any]] = []
    for o in outcomes:
        for e in o.events:
            if e.latitude is None or e.longitude is None:
                continue
            pts = [list(p) for p in e.path]
            distinct = len({(round(p[0], 9), round(p[1], 9)) for p in e.path}) >= 2
            geom: dict[str, Any] = (
                {"type": "LineString", "coordinates": pts}
                if distinct
                else {"type": "Point", "coordinates": [e.longitude, e.latitude]}
            )
            props: dict[str, Any] = {
                "bag": o.bag,
                "start_s": round(e.start_s, 6),
                "end_s": round(e.end_s, 6),
                "duration_s": round(e.duration_s, 6),
                "min_adhesion": e.min_adhesion,
                "mean_adhesion": e.mean_adhesion,
                "distance_m": e.distance_m if math.isfinite(e.distance_m) else None,
                "latitude": e.latitude,
                "longitude": e.longitude,
                "at_limit": e.at_limit,
            }
            feats.append({"type": "Feature", "geometry": geom, "properties": props})
    with _open(path, force) as fh:  # a feature per line (json's C encoder; indent= would use the Python one)
        fh.write('{"type": "FeatureCollection", "features": [\n')
        fh.write(",\n".join(json.dumps(f) for f in feats))
        fh.write("\n]}\n")
    return len(feats)


#: Bags labelled by name on the route panel up to this many.
MAX_BAG_LABELS = 40
#: The map shows at least this many degrees of latitude (about 200 m).
MIN_MAP_SPAN = 0.002


def plot_events(path: Path, outcomes: Sequence[BagOutcome], threshold: float, *, force: bool) -> None:
    """Write ``events.png``: the events on a latitude/longitude map of the routes (when any bag
    has positions) and along each bag's route (distance from the vehicle speed), coloured
    by their minimum adhesion."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    # One collection per kind of mark (routes, event stretches, event starts), not an artist per
    # event: a day of a fleet has thousands of events (16 bench bags, 240 events: 0.7 -> 0.2 s).
    ok = [o for o in outcomes if o.ok]
    mapped = [o for o in ok if o.has_position]
    n_ev = sum(len(o.events) for o in ok)
    rows = max(1, len(ok))
    route_h = min(8.0, 1.2 + 0.22 * rows)
    fig = Figure(figsize=(9.0, route_h + (5.0 if mapped else 0.0)), dpi=100)
    FigureCanvasAgg(fig)
    cmap = colormaps["autumn"]
    norm = Normalize(vmin=0.0, vmax=threshold)
    colour = ScalarMappable(norm=norm, cmap=cmap)
    axes = fig.subplots(2, 1, height_ratios=[5.0, route_h]) if mapped else [fig.add_subplot()]
    if mapped:
        ax = axes[0]
        lat0 = sum(lat for o in mapped for _, lat in o.route[:1]) / len(mapped)
        ax.add_collection(LineCollection([o.route for o in mapped], colors="0.75", linewidths=1.0, zorder=1))
        placed = [e for o in mapped for e in o.events if e.latitude is not None and e.longitude is not None]
        stretches = [e for e in placed if len(e.path) >= 2]
        if stretches:
            ax.add_collection(
                LineCollection(
                    [e.path for e in stretches],
                    colors=cmap(norm([e.min_adhesion for e in stretches])),
                    linewidths=4.0,
                    capstyle="round",
                    zorder=3,
                )
            )
        if placed:
            ax.scatter(
                [float(e.longitude or 0.0) for e in placed],  # not None: filtered above
                [float(e.latitude or 0.0) for e in placed],
                s=16.0,
                c=cmap(norm([e.min_adhesion for e in placed])),
                edgecolors="k",
                linewidths=0.4,
                zorder=4,
            )
        lons = [x for o in mapped for x, _ in o.route]
        lats = [y for o in mapped for _, y in o.route]
        k = max(0.05, math.cos(math.radians(lat0)))  # degrees of longitude per degree of latitude on the ground
        half = 0.55 * max((max(lats) - min(lats)), (max(lons) - min(lons)) * k, MIN_MAP_SPAN)
        cy, cx = 0.5 * (max(lats) + min(lats)), 0.5 * (max(lons) + min(lons))
        ax.set_ylim(cy - half, cy + half)
        ax.set_xlim(cx - half / k, cx + half / k)
        ax.set_aspect(1.0 / k, adjustable="box")
        ax.set_xlabel("longitude [deg]")
        ax.set_ylabel("latitude [deg]")
        ax.ticklabel_format(useOffset=False)
        ax.grid(alpha=0.3)
        ax.set_title(f"low-adhesion events (estimate < {threshold:g}), routes of {len(mapped)} bag(s)", fontsize=9)
        fig.colorbar(colour, ax=ax, label="minimum adhesion [-]", shrink=0.8)
    ax = axes[-1]
    ax.add_collection(
        LineCollection([[(0.0, i), (o.distance_m / 1e3, i)] for i, o in enumerate(ok)], colors="0.75", linewidths=1.0)
    )
    along = [(i, e) for i, o in enumerate(ok) for e in o.events]
    if along:
        ax.add_collection(
            LineCollection(
                [[(e.distance_m / 1e3, i), (e.end_distance_m / 1e3, i)] for i, e in along],
                colors=cmap(norm([e.min_adhesion for _, e in along])),
                linewidths=6.0,
                zorder=3,
            )
        )
        ax.scatter([e.distance_m / 1e3 for _, e in along], [i for i, _ in along], s=81.0, marker="|", c="k", zorder=4)
    ax.set_xlim(0.0, max([o.distance_m / 1e3 for o in ok] + [e.end_distance_m / 1e3 for _, e in along] + [1e-3]) * 1.02)
    ax.set_ylim(len(ok) - 0.5, -0.5)
    if len(ok) <= MAX_BAG_LABELS:
        ax.set_yticks(range(len(ok)), [Path(o.bag).name for o in ok], fontsize=7)
    else:
        ax.set_ylabel("bag")
    ax.set_xlabel("distance along the route [km] (from the vehicle speed)")
    ax.grid(alpha=0.3, axis="x")
    ax.set_title(f"{n_ev} event(s) in {len(ok)} bag(s)", fontsize=9)
    if not mapped:
        fig.colorbar(colour, ax=ax, label="minimum adhesion [-]")
    fig.tight_layout()
    with open(path, "wb" if force else "xb") as fh:
        fig.savefig(fh, format="png")
