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

from replay.rerun_sink.stream import (
    TIMELINE_FRAME,
    TIMELINE_LOG_TIME,
    TIMELINE_STAMP,
    RerunSinkError,
    escape_path,
)

__all__ = [
    "default_blueprint",
    "growing",
    "series_groups",
    "series_unit",
    "strategy_blueprint",
    "strategy_blueprint_rrd",
]

TIMELINES = (TIMELINE_LOG_TIME, TIMELINE_STAMP, TIMELINE_FRAME)


def _image_views(
    image_entities: Sequence[str],
    camera_frames: Mapping[str, str] | None = None,
    cloud_entities: Sequence[str] = (),
) -> tuple[list[str], list[rrb.View]]:
    """3D-view exclusions and one 2D view each for entities that hold 2D images.

    A 2D image inside a 3D view (without a pinhole) is an error in the viewer, and a 2D view
    of an image's whole subtree would pull in 3D children (a grid's textured ``plane``).
    An image placed in a camera's pinhole frame (``camera_frames``: entity → that 2D frame)
    stays in the 3D view (in its camera's frustum), and its 2D view, in that frame, shows the
    ``cloud_entities`` too (the viewer projects them into the image through the TF tree) and
    the camera's other 2D data (image boxes in the same frame)."""
    cameras = {f"/{e.strip('/')}": f for e, f in (camera_frames or {}).items()}
    clouds = [f"+ /{e.strip('/')}" for e in cloud_entities if e.strip("/")]
    paths = [f"/{e.strip('/')}" for e in image_entities if e.strip("/")]
    # 2D data of a camera that are not images (image boxes) join that camera's views.
    overlays = {f: [f"+ {e}" for e, g in sorted(cameras.items()) if g == f and e not in paths]
                for f in set(cameras.values())}
    # Excluding an entity hides its subtree in the viewer: a grid's textured plane below its
    # image is brought back by name.
    excluded = [rule for p in paths if p not in cameras
                for rule in (f"- {p}", f"+ {p}/plane")]
    views: list[rrb.View] = [
        rrb.Spatial2DView(origin=p, name=p.rsplit("/", 1)[-1] or p, contents=["+ $origin"])
        if p not in cameras else
        rrb.Spatial2DView(origin=p, name=_camera_view_name(p),
                          contents=["+ $origin", *overlays[cameras[p]], *clouds],
                          spatial_information=rrb.SpatialInformation(target_frame=cameras[p]))
        for p in paths
    ]
    return excluded, views


def _camera_view_name(path: str) -> str:
    """``/topics/kitti/image_02/compressed`` → ``kitti/image_02/compressed`` (the last part
    alone is often only the transport)."""
    return path.strip("/").removeprefix("topics/") or path


UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_m_s2", "m/s²"), ("_rad_s2", "rad/s²"), ("_rad_s", "rad/s"), ("_m_s", "m/s"),
    ("_deg", "°"), ("_rad", "rad"), ("_ms", "ms"), ("_hz", "Hz"), ("_nm", "N·m"),
    ("_fraction", "fraction"), ("_pct", "%"), ("_m", "m"), ("_s", "s"), ("_n", "N"),
)
"""Entity-name suffixes and the unit they mean (longest first)."""

MAX_PLOTS = 8
"""Series views in the default layout (tabs), unless there are more units than that."""


def series_unit(entity: str) -> str | None:
    """The unit an entity's name ends with (``…/range_m`` → ``m``), ``None`` if none."""
    leaf = entity.rstrip("/").rsplit("/", 1)[-1]
    for suffix, unit in UNIT_SUFFIXES:
        if leaf.endswith(suffix) and len(leaf) > len(suffix):
            return unit
    return None


def series_groups(series_entities: Sequence[str]) -> list[tuple[str, list[str]]]:
    """Plots for the series: one per unit, then one per topic for series without a unit (a
    generic message's fields); beyond :data:`MAX_PLOTS` the smallest unitless groups share an
    ``other`` plot (units are never mixed in one)."""
    by_unit: dict[str, list[str]] = {}
    unitless: dict[str, list[str]] = {}
    for e in sorted(series_entities):
        unit = series_unit(e)
        if unit is not None:
            by_unit.setdefault(unit, []).append(e)
        else:
            key = e.rsplit("/", 1)[0].removeprefix("topics/") or e
            unitless.setdefault(key, []).append(e)

    def order(groups: dict[str, list[str]]) -> list[tuple[str, list[str]]]:
        return sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0]))

    out = order(by_unit)
    rest = order(unitless)
    room = max(MAX_PLOTS - len(out), 1)
    if len(rest) <= room:
        return out + rest
    merged = [e for _, es in rest[room - 1:] for e in es]
    return [*out, *rest[: room - 1], ("other", merged)]


def _plot_views(series_entities: Sequence[str]) -> list[rrb.View]:
    if not series_entities:
        return [rrb.TimeSeriesView(origin="/", name="Series")]
    return [
        rrb.TimeSeriesView(origin="/", name=name, contents=[f"+ /{e.strip('/')}" for e in es])
        for name, es in series_groups(series_entities)
    ]


def growing(trajectory_entities: Sequence[str]) -> dict[str, rrb.VisibleTimeRanges]:
    """Overrides that show each trajectory entity with all its history up to the cursor."""
    ranges = rrb.VisibleTimeRanges([
        rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.cursor_relative())
        for tl in TIMELINES
    ])  # fmt: skip
    return {f"/{e.strip('/')}": ranges for e in trajectory_entities}


def default_blueprint(
    *,
    strategies: Sequence[str] = (),
    image_entities: Sequence[str] = (),
    series_entities: Sequence[str] = (),
    trajectory_entities: Sequence[str] = (),
    geo_entities: Sequence[str] = (),
    timeline: str | None = None,
    camera_frames: Mapping[str, str] | None = None,
    cloud_entities: Sequence[str] = (),
) -> rrb.Blueprint:
    """A 3D view of everything, 2D views of the images, plots (one per unit) and logs; one 3D
    view per strategy when given.

    Images in a camera's pinhole frame (``camera_frames``: image entity → 2D frame) are shown
    in 3D too, and their 2D views project the ``cloud_entities`` on them. With more than two
    images their views are tabs.

    Strategy ``name`` is expected under ``strategies/<name>/``; every strategy view shows the
    raw ``topics/`` and the ``tf/`` tree beside that strategy's products. Trajectories grow
    with the time cursor; ``timeline`` is the one the time panel starts on.
    """
    excluded, image_views = _image_views(image_entities, camera_frames, cloud_entities)
    excluded += [f"- /{e.strip('/')}" for e in geo_entities]
    overrides = growing(trajectory_entities)
    panel = [rrb.TimePanel(timeline=timeline)] if timeline else []
    plots = _plot_views(series_entities)
    maps: list[rrb.View] = (
        [rrb.MapView(origin="/", name="Map", contents=[f"+ /{e.strip('/')}" for e in geo_entities])]
        if geo_entities else []
    )
    side: list[rrb.View] = [
        *maps,
        *(image_views if len(image_views) <= 2 else [rrb.Tabs(*image_views)]),  # type: ignore[list-item]
        *(plots if len(plots) == 1 else [rrb.Tabs(*plots)]),  # type: ignore[list-item]
        rrb.TextLogView(origin="/", name="Log"),
    ]
    if not strategies:
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/", name="3D", contents=["+ /**", *excluded],
                                  overrides=overrides),  # type: ignore[arg-type]
                rrb.Vertical(*side),
                column_shares=[3, 2],
            ),
            *panel,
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
                overrides=overrides,  # type: ignore[arg-type]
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
        *panel,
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
