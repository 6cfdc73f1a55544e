"""Build a :class:`PathReference` from a validated path spec block."""

from __future__ import annotations

from pathlib import Path as FsPath

from rmpc_cli.errors import ReferenceDataError
from rmpc_cli.references import paths
from rmpc_cli.references.paths import PathReference
from rmpc_cli.spec import (
    CircleRef,
    DoubleLaneChangeRef,
    FigureEightRef,
    LaneChangeRef,
    TrackRef,
    WaypointsRef,
    _Ref,
)


def build_path_reference(ref: _Ref, base_dir: FsPath) -> PathReference:
    """The path a spec block describes (a waypoints file is relative to ``base_dir``)."""
    if isinstance(ref, LaneChangeRef):
        return PathReference(paths.lane_change(ref.offset, ref.start, ref.length))
    if isinstance(ref, DoubleLaneChangeRef):
        path, cones = paths.double_lane_change(ref.start, ref.vehicle_width)
        return PathReference(path, cones)
    if isinstance(ref, CircleRef):
        return PathReference(paths.circle(ref.radius))
    if isinstance(ref, FigureEightRef):
        return PathReference(paths.figure_eight(ref.radius))
    if isinstance(ref, TrackRef):
        return PathReference(paths.track())
    if isinstance(ref, WaypointsRef):
        points = paths.load_waypoints(base_dir / ref.file)
        try:
            return PathReference(paths.waypoints(points, ref.smoothing))
        except ValueError as exc:
            raise ReferenceDataError(f"{base_dir / ref.file}: {exc}") from None
    raise ReferenceDataError(f"reference.shape: {ref!r} is not a path shape")
