"""Strategy colours: the same in the report's figures and in the Rerun blueprint.

The ``i``-th strategy of an experiment (in the experiment file's order) gets the ``i``-th
colour of matplotlib's ``tab10`` (cycled), as 8-bit RGB; figures scale it to 0..1.
"""

from __future__ import annotations

__all__ = ["STRATEGY_RGB", "strategy_rgb"]

STRATEGY_RGB: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip
"""matplotlib's ``tab10`` (``#1f77b4``, ``#ff7f0e``, …) as 8-bit RGB."""


def strategy_rgb(index: int) -> tuple[int, int, int]:
    """The colour of the ``index``-th strategy."""
    return STRATEGY_RGB[index % len(STRATEGY_RGB)]
