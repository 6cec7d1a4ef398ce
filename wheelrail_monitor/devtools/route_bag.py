"""Sample bags with a route: :func:`~.sample_bag.write_sample_bag`'s topics plus ``/gnss/fix``
(``sensor_msgs/msg/NavSatFix``) along a straight route (``fleet`` tests and benchmark)."""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rclpy.serialization import serialize_message
from sensor_msgs.msg import NavSatFix, NavSatStatus

from wheelrail_monitor.app.fleet.events import distance_along
from wheelrail_monitor.app.fleet.gnss import GNSS_FIX, GNSS_TYPE
from wheelrail_monitor.bag import BagReader, BagWriter
from wheelrail_monitor.devtools.sample_bag import write_sample_bag

__all__ = ["EARTH_RADIUS", "Route", "write_route_bag"]

#: Mean earth radius [m] (a straight route is short enough for a sphere).
EARTH_RADIUS = 6_371_000.0


@dataclass(frozen=True)
class Route:
    """A straight route: start point and heading (CONTRACT section 8 ``route``).

    Attributes
    ----------
    latitude, longitude : float
        Start [deg].
    heading : float
        [deg] clockwise from north.
    """

    latitude: float
    longitude: float
    heading: float = 90.0

    def at(self, distance: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(latitude, longitude) [deg] at ``distance`` [m] along the route."""
        h = math.radians(self.heading)
        north, east = distance * math.cos(h), distance * math.sin(h)
        lat = self.latitude + np.degrees(north / EARTH_RADIUS)
        lon = self.longitude + np.degrees(east / (EARTH_RADIUS * math.cos(math.radians(self.latitude))))
        return lat, lon


def write_route_bag(
    directory: str | os.PathLike[str],
    rows: Sequence[Sequence[float | str]],
    *,
    rate: float,
    route: Route,
    gnss_rate: float = 10.0,
    force: bool = False,
    **sample: Any,
) -> Path:
    """:func:`write_sample_bag` plus ``/gnss/fix`` at ``gnss_rate`` along ``route``.

    The fix of sample k (every ``rate / gnss_rate`` samples) is stamped and logged at ``t_k``
    and lies at the distance travelled since the first sample (trapezoidal integral of the
    rows' speed). ``sample`` goes to :func:`write_sample_bag`.
    """
    out = Path(directory)
    tmp = out.with_name(out.name + ".plain")
    write_sample_bag(tmp, rows, rate=rate, force=True, **sample)
    t = np.array([r[0] for r in rows], float)
    lat, lon = route.at(distance_along(t, np.array([r[3] for r in rows], float)))
    every = max(1, int(round(rate / gnss_rate)))
    fix = NavSatFix()
    fix.header.frame_id = "gnss"
    fix.status.status = NavSatStatus.STATUS_FIX
    fix.status.service = NavSatStatus.SERVICE_GPS
    fix.position_covariance_type = NavSatFix.COVARIANCE_TYPE_APPROXIMATED
    fixes: list[tuple[int, bytes]] = []
    for k in range(0, len(t), every):
        ns = int(round(t[k] * 1e9))
        fix.header.stamp.sec, fix.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        fix.latitude, fix.longitude, fix.altitude = float(lat[k]), float(lon[k]), 10.0
        fixes.append((ns, bytes(serialize_message(fix))))
    offset = int(sample.get("log_offset_ns", 0))
    with BagReader(tmp) as r, BagWriter(out, force=force) as w:
        for info in r.topics.values():
            w.add_topic(info.name, info.type)
        w.add_topic(GNSS_FIX, GNSS_TYPE)
        fi = 0
        for m in r.messages():
            while fi < len(fixes) and fixes[fi][0] + offset <= m.log_time:
                w.write(GNSS_FIX, fixes[fi][1], fixes[fi][0] + offset, fixes[fi][0] + offset)
                fi += 1
            w.write(m.topic, m.data, m.log_time, m.publish_time)
        for ns, data in fixes[fi:]:
            w.write(GNSS_FIX, data, ns + offset, ns + offset)
    shutil.rmtree(tmp)
    return out
