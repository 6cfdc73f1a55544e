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
        return PathReference(paths.lane_change(ref.offset, ref.start, ref.length),
                             lane_width=ref.lane_width)
    if isinstance(ref, DoubleLaneChangeRef):
        path, cones = paths.double_lane_change(ref.start, ref.vehicle_width)
        lanes = paths.dlc_lanes(path, paths.dlc_sections(ref.start, ref.vehicle_width))
        return PathReference(path, cones, lane_width=ref.lane_width, lanes=lanes)
    if isinstance(ref, CircleRef):
        return PathReference(paths.circle(ref.radius), lane_width=ref.lane_width)
    if isinstance(ref, FigureEightRef):
        return PathReference(paths.figure_eight(ref.radius), lane_width=ref.lane_width)
    if isinstance(ref, TrackRef):
        return PathReference(paths.track(), lane_width=ref.lane_width)
    if isinstance(ref, WaypointsRef):
        points = paths.load_waypoints(base_dir / ref.file)
        try:
            return PathReference(paths.waypoints(points, ref.smoothing),
                                 lane_width=ref.lane_width)
        except ValueError as exc:
            raise ReferenceDataError(f"{base_dir / ref.file}: {exc}") from None
    raise ReferenceDataError(f"reference.shape: {ref!r} is not a path shape")
