"""wheelrail_monitor: adhesion condition monitoring at the wheel-rail interface.

The package follows the pipeline of the method (Hussain & Mei, "Design of fuzzy inference
system for condition monitoring at wheel-rail interface"):

simulate (``creep``, ``params``, ``track``, ``imu``, ``wheelset``, ``scenario``, ``simulate``)
-> filter (``kalman``) -> window (``window``) -> infer (``fis``) -> control (``control``),
with ``pipeline`` running them in lockstep or in batch, ``nodes`` wrapping each stage as a
ROS 2 node, and ``bag`` / ``cli`` beside them. The core modules never import rclpy.
"""

__version__ = "0.1.0"
