"""wheelrail_monitor: adhesion condition monitoring at the wheel-rail interface.

The package follows the pipeline of the method (Hussain & Mei, "Design of fuzzy inference
system for condition monitoring at wheel-rail interface"):

simulate (``creep``, ``params``, ``track``, ``imu``, ``wheelset``, ``scenario``, ``simulate``)
-> filter (``kalman``) -> window (``window``) -> infer (``fis``) -> control (``control``),
with ``pipeline`` running them in lockstep or in batch, ``nodes`` wrapping each stage as a
ROS 2 node, and ``bag`` / ``cli`` beside them. The core modules never import rclpy.
"""

import os as _os

# The matrices here are 5x5 to 20x20: a multi-threaded BLAS only adds thread wake-ups (measured
# 1.9x slower batch estimation, 3x slower per-sample filtering on 2 cores) and competes with the
# other node processes. Set before numpy is first imported; a user's own setting is kept.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
