"""Simulators that write real recordings (real message types, ground truth in the same file).

The indoor simulator (:mod:`replay.simulate.indoor`) models a TurtleBot3 Waffle Pi-like robot
with a 2D LiDAR, two ultrasonic sensors and a depth camera in rooms with glass panels, low
obstacles and mesh curtains.
"""

from __future__ import annotations

from replay.simulate.errors import SimulationError
from replay.simulate.indoor import SimulationSummary, simulate_indoor
from replay.simulate.indoor_world import LAYOUTS, IndoorWorld, OccupancyMap, Segment

__all__ = [
    "LAYOUTS",
    "IndoorWorld",
    "OccupancyMap",
    "Segment",
    "SimulationError",
    "SimulationSummary",
    "simulate_indoor",
]
