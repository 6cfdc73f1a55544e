"""The closed loop's view of a path: its tracker (windows, cross-track errors) and the
:class:`PathReference` that holds a path with its lanes, cones and laps."""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from rmpc_cli.errors import ReferenceDataError
from rmpc_cli.references.base import (
    Drawing,
    ErrorSample,
    FloatArray,
    StationWindow,
    Window,
    unwrap_near,
)
from rmpc_cli.references.geometry import Path, wrap_arclength
from rmpc_cli.references.pathkernel import WindowPlan


class PathTracker:
    """Per-run progress along a path: preview windows and cross-track errors.

    The window (what the controller sees) and the error (the metric, on the TRUE position)
    each remember their own progress ``s`` (m). Each search covers only
    ``[s - lookback, s + lookahead]`` around the remembered progress, with
    ``lookback = max(min_window, 2 d)`` and ``lookahead = max(min_window, 5 d)``, ``d`` the
    distance driven per call (the window's speed times ``ts`` for windows; the tracker's
    speed, the plant's true one in the closed loop, times the elapsed time for errors).
    That tolerates noise and speed mismatch of a few metres per step, yet keeps progress off
    other passes of the path (a figure-eight crossing is one loop, 2 pi r, away). The first
    search of each covers ``[-min_window, min(first_search, length / 2)]``. A search with the
    same point and window as the one before (the error's, without measurement noise) reuses
    its answer.

    With a ``period`` (a closed path, one lap in m) the path goes round for ever: a search or
    a window beyond the samples continues from the lap's start (:func:`wrap_arclength`), and
    progress keeps increasing past one lap. Before ``s = 0`` (the first search looks a little
    back) and on a path without a period, the path continues straight, as :class:`Path` does.

    Parameters
    ----------
    path : Path
        The path.
    speed : float
        Vehicle speed V (m/s), > 0: the plant's true speed in the closed loop, which bounds
        the error's search (the metric may know the truth); a window is spaced at the speed
        its caller gives (the speed the controller assumes), this one by default.
    min_window : float, optional
        Smallest lookback and lookahead (m).
    first_search : float, optional
        Arc length (m) searched from the start on the first call.
    period : float or None, optional
        Lap length (m) of a closed path, ``0 < period <= path.span``; None: an open path.
    stations : bool, optional
        Give each window the arc lengths of its points, ``s* + i V ts`` (m, not wrapped
        onto a lap: the progress the lane metrics use), for the lane bounds
        (:mod:`rmpc_cli.controllers.lane`). Off by default: no work without lane bounds.
    """

    def __init__(self, path: Path, speed: float, min_window: float = 3.0,
                 first_search: float = 50.0, period: float | None = None,
                 stations: bool = False) -> None:
        if speed <= 0 or min_window <= 0:
            raise ValueError("PathTracker needs speed > 0 and min_window > 0")
        if period is not None and not 0 < period <= path.span:
            raise ValueError(f"a closed path's period must lie in (0, {path.span}], "
                             f"got {period}")
        self._period = None if period is None else float(period)
        self._path = path
        self._kernel = path.kernel
        self._speed = float(speed)
        self._min = float(min_window)
        self._first = max(min(first_search, path.length / 2), self._min)
        self._s_window: float | None = None
        self._s_error: float | None = None
        self._t_error: float | None = None
        self._plan: WindowPlan | None = None
        self._stations = bool(stations)
        # the last search, (px, py, lo, hi) as bytes, and its answer: without measurement
        # noise the error's search repeats the window's exactly
        self._last: tuple[bytes, tuple[float, float, float, float]] | None = None

    def _locate(self, point: FloatArray, hint: float | None,
                step: float) -> tuple[float, float, float, float]:
        """``(s, cross_track, x, y)`` of the path point nearest ``point[:2]`` around ``hint``."""
        if hint is None:
            lo, hi = 0.0 - self._min, 0.0 + self._first
        else:
            lo, hi = hint - max(self._min, 2.0 * step), hint + max(self._min, 5.0 * step)
        if not hi > lo:
            raise ValueError(f"empty search window [{lo}, {hi}]")
        px, py = float(point[0]), float(point[1])
        key = _SEARCH_KEY.pack(px, py, lo, hi)
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        if self._period is None or not hi > self._kernel.span:
            found = self._kernel.locate(px, py, float(lo), float(hi))
        else:
            found = self._locate_round(px, py, float(lo), float(hi), self._period)
        self._last = (key, found)
        return found

    def _locate_round(self, px: float, py: float, lo: float, hi: float,
                      period: float) -> tuple[float, float, float, float]:
        """:meth:`_locate` on a closed path for a window reaching past the samples.

        The window ``[lo, hi]`` is cut where it leaves the samples; each piece is shifted
        back by whole laps onto them and searched; the nearest answer wins (the first on a
        tie), its arc length shifted forward again.
        """
        span = self._kernel.span
        hi = min(hi, lo + span)   # the samples hold a whole lap: more repeats the same points
        shift = 0.0 if not lo > span else period * math.ceil((lo - span) / period)
        a = lo - shift
        best: tuple[float, float, float, float] | None = None
        best2 = math.inf
        while True:
            b = hi - shift
            top = b if b <= span else span
            if top > a or best is None:
                s, cross, x, y = self._kernel.locate(px, py, a, top)
                d2 = (px - x) * (px - x) + (py - y) * (py - y)
                if best is None or d2 < best2:
                    best, best2 = (s + shift, cross, x, y), d2
            if b <= span:
                return best
            shift += period
            a = span - period

    def _ahead(self, step: float, horizon: int) -> WindowPlan:
        """The window offsets ``step * i`` (m), i = 1..horizon, and buffers, kept for the run."""
        plan = self._plan
        if plan is None or plan.step != step or plan.horizon != horizon:
            plan = self._plan = WindowPlan(step, horizon)
        return plan

    def window(self, t: float, measured: FloatArray, ts: float, horizon: int,
               speed: float | None = None) -> Window:
        """Reference window for prediction steps 1..``horizon`` (docs/controllers.md, section 1).

        Starts at the path point s* nearest the MEASURED position (m) ``measured[:2]``; the
        points are at ``s* + i v ts``, ``v`` = ``speed`` (m/s, the speed the controller
        assumes; default the tracker's); headings (rad) are unwrapped near ``measured[2]``.
        """
        if ts <= 0 or horizon < 1:
            raise ValueError("window needs ts > 0 and horizon >= 1")
        step = (self._speed if speed is None else speed) * ts
        s_star = self._locate(measured, self._s_window, step)[0]
        self._s_window = s_star
        plan = self._ahead(step, horizon)
        stations = s_star + plan.offsets if self._stations else None
        anchor = float(measured[2])
        period = self._period
        if period is not None:   # a later lap: the same place on the samples
            s_star = wrap_arclength(s_star, self._kernel.span, period)
        fast = self._kernel.window(s_star, plan, anchor)
        if fast is not None:
            if stations is not None:
                return StationWindow(points=fast[0], headings=fast[1], stations=stations)
            return Window(points=fast[0], headings=fast[1])
        s = s_star + plan.offsets
        if period is not None:
            span = self._kernel.span
            s = np.where(s > span, np.minimum(s - period * np.ceil((s - span) / period), span),
                         s)
        pts, heads = self._path.sample(s)
        if stations is not None:
            return StationWindow(points=pts, headings=unwrap_near(heads, anchor),
                                 stations=stations)
        return Window(points=pts, headings=unwrap_near(heads, anchor))

    def error(self, t: float, true_state: FloatArray) -> ErrorSample:
        """Signed cross-track error (m, positive left) of the TRUE position; progress = s (m)."""
        elapsed = 0.0 if self._t_error is None else abs(t - self._t_error)
        s, cross, x_ref, y_ref = self._locate(true_state, self._s_error, self._speed * elapsed)
        self._s_error, self._t_error = s, t
        return ErrorSample(error=cross, x_ref=x_ref, y_ref=y_ref, progress=s)


_SEARCH_KEY = struct.Struct("<4d")
"""Bit patterns of a search's (px, py, lo, hi): equal keys, equal answers."""


@dataclass(frozen=True)
class PathReference:
    """A path reference as the closed loop uses it (``kind = "path"``).

    Attributes
    ----------
    path : Path
        The centre line.
    cones : list of ndarray, each shape (k, 2)
        Cone rows (m) to draw (e.g. of the double lane change); may be empty.
    """

    path: Path
    cones: list[FloatArray] = field(default_factory=list)
    kind: Literal["signal", "path"] = "path"
    #: lap length (m) of a closed path (it goes round for ever); None for an open path
    period: float | None = None
    #: laps (closed) or passes (open) that the default duration drives
    laps: float = 1.0
    #: lane width (m) wherever no gated lane is given
    lane_width: float = 3.5
    #: gated lanes ``(s_start, s_end, width)`` (m): e.g. the cone lanes of the double lane
    #: change, which override ``lane_width`` for ``s_start <= s < s_end``
    lanes: tuple[tuple[float, float, float], ...] = ()

    def tracker(self, speed: float, stations: bool = False) -> PathTracker:
        """A fresh :class:`PathTracker` at ``speed`` m/s (``stations``: see there)."""
        return PathTracker(self.path, speed, period=self.period, stations=stations)

    def default_duration(self, speed: float) -> float | None:
        """Time (s) to drive :attr:`laps` times :attr:`Path.length` at ``speed`` m/s.

        Raises
        ------
        UserError
            If that time is not a finite number (a speed far too small for the path).
        """
        duration = self.laps * self.path.length / speed
        if not math.isfinite(duration):
            raise ReferenceDataError(
                f"vehicle.speed: {speed:g} m/s is too slow for a {self.path.length:g} m path"
                " (the default duration is not a finite number); give simulation.duration")
        return duration

    def end(self) -> float | None:
        """Arc length (m) where an open path ends, None for a closed one (it never ends)."""
        return None if self.period is not None else self.path.length

    def initial_pose(self) -> tuple[float, float, float] | None:
        """The path's start ``(x, y, psi)`` (m, m, rad)."""
        return self.path.start_pose()

    def drawing(self, t_end: float, speed: float) -> Drawing:
        """Centre line from s = 0 to ``max(length, t_end * speed)`` (straight past the end);
        one lap of a closed path."""
        s_end = self.path.length if self.period is not None else max(self.path.length,
                                                                      t_end * speed)
        line, _ = self.path.sample(np.linspace(0.0, s_end, min(4001, math.ceil(s_end / 0.25) + 2)))
        return Drawing(line=line, cones=[c.copy() for c in self.cones])

    def lane_half_width(self, s: FloatArray) -> FloatArray:
        """Half the lane width (m) at arc lengths ``s`` (m): a gated lane's where one covers
        s (the last one listed where several do), else ``lane_width / 2`` (past the path's
        end too)."""
        s = np.asarray(s, dtype=float)
        if not self.lanes:
            return np.full(s.shape, 0.5 * self.lane_width)
        table = self._lane_table
        if table is None:  # lanes out of order or overlapping: one pass per lane
            half = np.full(s.shape, 0.5 * self.lane_width)
            for start, end, width in self.lanes:
                half[(s >= start) & (s < end)] = 0.5 * width
            return half
        # sorted, disjoint lanes (the controllers' lane bounds ask every step): the number
        # of edges at or below s is odd inside a lane [start, end), even outside (NaN too)
        edges, halves = table
        out: FloatArray = halves[np.searchsorted(edges, s, side="right")]
        return out

    @functools.cached_property
    def _lane_table(self) -> tuple[FloatArray, FloatArray] | None:
        """Edges ``[s0, s1, s0', s1', ...]`` (m) and the half-width after each number of
        edges, for sorted disjoint :attr:`lanes` (None otherwise)."""
        edges = np.array([e for start, end, _ in self.lanes for e in (start, end)], dtype=float)
        if not (np.all(np.diff(edges) >= 0.0) and np.all(edges[1::2] > edges[::2])):
            return None
        outside = 0.5 * self.lane_width
        halves = [outside]
        for _, _, width in self.lanes:
            halves += [0.5 * width, outside]
        return edges, np.array(halves)

    def allowed_half_width(self, s: FloatArray, vehicle_width: float) -> FloatArray:
        """Half the lane (:meth:`lane_half_width`) minus half the car (m), at ``s`` (m)."""
        return self.lane_half_width(s) - 0.5 * vehicle_width

    def allowed_steps(self, vehicle_width: float) -> tuple[FloatArray, FloatArray] | None:
        """:meth:`allowed_half_width` as a step function: edges (k,) (m) and values (k + 1,)
        (m) such that ``values[searchsorted(edges, s, side="right")]`` is
        ``allowed_half_width(s, vehicle_width)`` bit for bit (each value is the same
        subtraction of the same half-width); None where the lanes are out of order or
        overlap (then only :meth:`allowed_half_width` answers)."""
        if not self.lanes:
            return np.empty(0), np.array([0.5 * self.lane_width]) - 0.5 * vehicle_width
        table = self._lane_table
        if table is None:
            return None
        edges, halves = table
        return edges, halves - 0.5 * vehicle_width
