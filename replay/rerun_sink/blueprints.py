"""Blueprints: a run's default layout, and strategies side by side.

Blueprints: the default layout of a run, and strategies side by side (one 3D view each and
overlaid error plots), also as an ``.rrd`` of its own to merge with the data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from replay.rerun_sink.stream import RerunSinkError, escape_path

__all__ = ["default_blueprint", "strategy_blueprint", "strategy_blueprint_rrd"]


def _image_views(image_entities: Sequence[str]) -> tuple[list[str], list[rrb.View]]:
    """3D-view exclusions and one 2D view each for entities that hold 2D images.

    A 2D image inside a 3D view (without a pinhole) is an error in the viewer, and a 2D view
    of an image's whole subtree would pull in 3D children (a grid's textured ``plane``)."""
    paths = [f"/{e.strip('/')}" for e in image_entities if e.strip("/")]
    excluded = [f"- {p}" for p in paths]
    views: list[rrb.View] = [
        rrb.Spatial2DView(origin=p, name=p.rsplit("/", 1)[-1] or p, contents=["+ $origin"])
        for p in paths
    ]
    return excluded, views


def default_blueprint(
    *, strategies: Sequence[str] = (), image_entities: Sequence[str] = ()
) -> rrb.Blueprint:
    """A 3D view of everything, 2D views of the images, plots and logs; one 3D view per
    strategy when given.

    Strategy ``name`` is expected under ``strategies/<name>/``; every strategy view shows the
    raw ``topics/`` and the ``tf/`` tree beside that strategy's products.
    """
    excluded, image_views = _image_views(image_entities)
    side: list[rrb.View] = [
        *image_views[:2],
        rrb.TimeSeriesView(origin="/", name="Series"),
        rrb.TextLogView(origin="/", name="Log"),
    ]
    if not strategies:
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/", name="3D", contents=["+ /**", *excluded]),
                rrb.Vertical(*side),
                column_shares=[3, 2],
            ),
            auto_views=False,
        )
    views: list[rrb.View] = []
    for name in strategies:
        base = f"/strategies/{rr.escape_entity_path_part(name)}"
        views.append(
            rrb.Spatial3DView(
                origin="/",
                name=name,
                contents=["+ /topics/**", "+ /tf/**", "+ /tf_roots/**", f"+ {base}/**",
                          *excluded],
            )
        )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(*views),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/strategies", name="Series"),
                rrb.TextLogView(origin="/", name="Log"),
            ),
            row_shares=[3, 1],
        ),
        auto_views=False,
    )


def strategy_blueprint(
    *,
    strategies: Sequence[str],
    truth_entities: Sequence[str] = (),
    product_entities: Mapping[str, Sequence[str]] | None = None,
    error_series: Sequence[str] = (),
    labels: Mapping[str, str] | None = None,
    image_entities: Sequence[str] = (),
    colors: Mapping[str, tuple[int, int, int]] | None = None,
) -> rrb.Blueprint:
    """One 3D view per strategy side by side (same origin ``/``, the TF tree, the ground truth
    entities and that strategy's products), and one time-series view per error series that
    overlays every strategy's ``strategies/<name>/<series>``.

    ``product_entities[name]`` are entity paths (``strategies/<name>/modules/<m>/<o>`` or a raw
    ``topics/…`` entity); without them a view shows everything under ``strategies/<name>``.
    ``image_entities`` hold 2D images (a grid's image beside its textured plane): they are kept
    out of the 3D views. ``colors`` (strategy → RGB, :mod:`replay.palette`) colour each
    strategy's line in the error plots as in the report's figures.
    """
    if not strategies:
        raise RerunSinkError("strategy_blueprint needs at least one strategy")
    products = product_entities or {}
    names = labels or {}
    views: list[rrb.View] = []
    for name in strategies:
        base = f"/strategies/{escape_path(name)}"
        contents = ["+ /tf/**", "+ /tf_roots/**"]
        contents += [f"+ /{escape_path(e)}/**" for e in truth_entities if e]
        own = [e for e in products.get(name, ()) if e]
        contents += [f"+ /{escape_path(e)}/**" for e in own] or [f"+ {base}/**"]
        contents.append(f"- {base}/errors/**")
        contents += _image_views(image_entities)[0]
        views.append(rrb.Spatial3DView(origin="/", name=names.get(name, name),
                                       contents=contents))
    side = rrb.Horizontal(*views) if len(views) <= 3 else rrb.Grid(*views)
    tint = colors or {}
    plots: list[rrb.View] = [
        rrb.TimeSeriesView(
            origin="/strategies",
            name=series.strip("/").replace("errors/", "") + " per frame",
            contents=[f"+ /strategies/{escape_path(n)}/{escape_path(series)}/**"
                      for n in strategies],
            overrides={f"/strategies/{escape_path(n)}/{escape_path(series)}":
                       rr.SeriesLines.from_fields(colors=[tint[n]])
                       for n in strategies if n in tint} or None,
        )
        for series in error_series
    ]
    if not plots:
        return rrb.Blueprint(side, auto_views=False, collapse_panels=False)
    return rrb.Blueprint(
        rrb.Vertical(side, rrb.Horizontal(*plots), row_shares=[3, 1]),
        auto_views=False,
    )


def strategy_blueprint_rrd(
    path: str | Path, *, recording_id: str, strategies: Sequence[str], **kwargs: Any
) -> Path:
    """Write an ``.rrd`` that holds only :func:`strategy_blueprint` (sent as the default) for
    the recording ``recording_id``; merge it with the data parts (:func:`merge_rrds`)."""
    out = Path(path)
    blueprint = strategy_blueprint(strategies=strategies, **kwargs)
    stream = rr.RecordingStream("fusion-replay", recording_id=recording_id, make_default=False,
                                make_thread_default=False)
    try:
        stream.save(str(out), default_blueprint=blueprint)
        stream.flush()
    except (OSError, RuntimeError, ValueError) as err:
        raise RerunSinkError(f"{out}: cannot write the blueprint: {err}") from err
    finally:
        stream.disconnect()
    return out
