"""``python -m wheelrail_monitor`` is the ``wheelrail-monitor`` console script."""

from wheelrail_monitor.cli import console

console()
