"""``fusion-replay convert``: recordings between formats, benchmark datasets into recordings."""

from __future__ import annotations

import click

from replay.convert.kitti import kitti
from replay.everyday import convert_bag, convert_mcap, convert_ros2

__all__ = ["convert"]


@click.group(name="convert")
def convert() -> None:
    """Convert recordings between ROS1 bags, MCAP and ROS2 bags (schemas kept), and datasets
    into recordings (real message types, ground truth in the same file)."""


convert.add_command(kitti)
convert.add_command(convert_bag)
convert.add_command(convert_mcap)
convert.add_command(convert_ros2)
