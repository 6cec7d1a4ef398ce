"""Where the package's shared files (``config/``) live.

In a source checkout or an editable install they are next to the package; in an installed
package (``pip install .`` or colcon) they are under ``<prefix>/share/wheelrail_monitor/``,
as ament_python lays them out.
"""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "wheelrail_monitor"


def share_dir() -> Path:
    """Directory holding ``config/`` and ``package.xml``."""
    source = Path(__file__).resolve().parent.parent
    if (source / "config").is_dir() and (source / "package.xml").is_file():
        return source
    for prefix in (Path(sys.prefix), Path(sys.base_prefix)):
        cand = prefix / "share" / PACKAGE
        if (cand / "config").is_dir():
            return cand
    return source


def config_path(name: str) -> Path:
    """Path of a default configuration file, e.g. ``config_path("wheelset.yaml")``."""
    return share_dir() / "config" / name
