"""ament_python package definition of wheelrail_monitor.

Builds with colcon on a full ROS 2 Jazzy install (``setup.cfg`` puts the node executables
under ``lib/wheelrail_monitor`` for ``ros2 run``) and with plain ``pip`` into a virtual
environment (``make run`` / ``make test``), where the same entry points land in ``bin/``.
"""

import runpy
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup  # type: ignore[import-untyped]  # no types-setuptools pinned

PACKAGE = "wheelrail_monitor"

# The node registry is wheelrail_monitor/interface.py (ROS-free, standard library only): read
# as a file, so that building needs none of the package's dependencies.
_INTERFACE = runpy.run_path(str(Path(__file__).resolve().parent / PACKAGE / "interface.py"))
#: name = module:main of every node (each takes standard --ros-args).
NODE_SCRIPTS = [node.entry_point for node in _INTERFACE["NODES"].values()]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="wheelrail_monitor developers",
    maintainer_email="wheelrail-monitor@example.org",
    description="Wheel-rail adhesion condition monitoring from wheelset inertial sensors (ROS 2).",
    license="Apache-2.0",
    python_requires=">=3.11",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "wheelrail-monitor = wheelrail_monitor.cli:console",
            *NODE_SCRIPTS,
        ],
    },
)
