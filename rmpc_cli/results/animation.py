"""``rmpc animate``: a run as a moving picture (docs/gallery.md, "Animation").

Each frame shows the car (a rectangle of the vehicle's width with its four wheels, the front
ones turned by the applied steering angle), the path with its lane edges (a signal: the
reference y against x), the trail driven so far and, when the run logged them
(``simulation.log_predictions``, ``predictions.npz``), the controller's predicted positions
over its horizon at that step. The view follows the car. Frames are the steps at ``fps``
frames per simulated second, so the animation plays in real time.

GIF through matplotlib's Pillow writer; MP4 through its ffmpeg writer when ``ffmpeg`` is on
the PATH. The file is written under a temporary name and renamed.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import animation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from rmpc_cli.errors import UserError
from rmpc_cli.references.base import Reference
from rmpc_cli.results.figures import run_title
from rmpc_cli.results.run import Run

#: the frame rates ``--fps`` accepts, frames per second
FPS_RANGE = (1, 50)
#: at most this many frames (a longer run needs a lower ``--fps``)
MAX_FRAMES = 3000
#: the formats by file suffix
FORMATS = (".gif", ".mp4")
#: the car's overhang before the front and behind the rear axle, m; a wheel's length and width, m
OVERHANG_M = 0.8
WHEEL_M = (0.7, 0.25)


class AnimationError(UserError):
    """Bad ``rmpc animate`` input (one line, exit code 2)."""


def frame_steps(steps: int, ts: float, fps: int) -> list[int]:
    """The steps shown, at ``fps`` frames per simulated second (every ``round(1 / (fps
    Ts))``-th step, at least every one), the last step always included."""
    stride = max(1, round(1.0 / (fps * ts)))
    shown = list(range(0, steps, stride))
    if steps and shown[-1] != steps - 1:
        shown.append(steps - 1)
    return shown


def check_request(out: Path, fps: int) -> None:
    """Refuse an unknown suffix, ``fps`` out of :data:`FPS_RANGE`, or MP4 without ffmpeg
    (:class:`AnimationError`), before anything is drawn."""
    if out.suffix.lower() not in FORMATS:
        raise AnimationError(f"--out {out}: unknown format {out.suffix or '(no suffix)'!r}; "
                             "write a .gif or an .mp4")
    lo, hi = FPS_RANGE
    if not lo <= fps <= hi:
        raise AnimationError(f"--fps {fps}: out of range ({lo} to {hi} frames per second)")
    if out.suffix.lower() == ".mp4" and not animation.FFMpegWriter.isAvailable():
        raise AnimationError(f"--out {out}: writing .mp4 needs ffmpeg, which is not on the "
                             "PATH; install it, or write a .gif")


def car_outline(x: float, y: float, psi: float, delta: float, lf: float, lr: float,
                width: float) -> list[np.ndarray]:
    """The body and the four wheels of the car at its centre of mass ``(x, y)`` (m), heading
    ``psi`` and steering angle ``delta`` (rad): each a (4, 2) polygon in m, body first, then
    the front wheels (turned by ``delta``), then the rear ones."""
    heading = np.array([math.cos(psi), math.sin(psi)])
    normal = np.array([-heading[1], heading[0]])
    centre = np.array([x, y])

    def box(mid: np.ndarray, along: np.ndarray, half_len: float, half_wid: float) -> np.ndarray:
        side = np.array([-along[1], along[0]])
        return np.array([mid + sx * half_len * along + sy * half_wid * side
                         for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])

    front, rear = lf + OVERHANG_M, lr + OVERHANG_M
    body = box(centre + 0.5 * (front - rear) * heading, heading, 0.5 * (front + rear),
               0.5 * width)
    steered = np.array([math.cos(psi + delta), math.sin(psi + delta)])
    track = 0.5 * width - 0.5 * WHEEL_M[1] - 0.05
    parts = [body]
    for axle, direction in ((lf, steered), (-lr, heading)):
        for side in (1.0, -1.0):
            mid = centre + axle * heading + side * track * normal
            parts.append(box(mid, direction, 0.5 * WHEEL_M[0], 0.5 * WHEEL_M[1]))
    return parts


def lane_edges(line: np.ndarray, half: Callable[[np.ndarray], np.ndarray | None]
               ) -> tuple[np.ndarray, np.ndarray] | None:
    """The left and right lane edges (each (n, 2), m) of a centre line (n, 2) sampled from
    arc length 0, ``half`` giving half the lane (m) at arc lengths (m)."""
    if len(line) < 2:
        return None
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    widths = half(s)
    if widths is None:
        return None
    tangent = np.gradient(line, axis=0)
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    norm[norm == 0] = 1.0
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) / norm[:, None]
    offset = normal * np.asarray(widths, dtype=float)[:, None]
    return line + offset, line - offset


@dataclass(frozen=True)
class Written:
    """What :func:`write_animation` wrote: the file and its number of frames."""

    path: Path
    frames: int


#: dots per inch of the frames
DPI = 80


def _hold_layout(fig: Figure) -> None:
    """Keep the first frame's layout for every frame: solving it again each frame cost
    two thirds of a frame's time and made the axes jitter as tick labels changed width."""
    fig.set_layout_engine("none")


def _write_gif(fig: Figure, canvas: FigureCanvasAgg, path: Path, fps: int,
               steps: Sequence[int], draw: Callable[[int], None]) -> None:
    """The frames drawn once each on the figure's Agg canvas and saved by Pillow as a
    looping GIF (what matplotlib's ``PillowWriter`` writes, which draws every frame twice)."""
    from PIL import Image

    fig.set_dpi(DPI)
    frames = []
    for i, k in enumerate(steps):
        draw(k)
        canvas.draw()
        frames.append(Image.frombuffer("RGBA", canvas.get_width_height(),
                                       bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1))
        if i == 0:
            _hold_layout(fig)
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:],
                   duration=int(1000 / fps), loop=0)


def write_animation(run: Run, reference: Reference, out: Path, fps: int,
                    predictions: np.ndarray | None = None, title: str = "") -> Written:
    """Animate ``run`` into ``out`` (.gif or .mp4, :func:`check_request` first).

    Parameters
    ----------
    run : Run
        The run (its x, y, psi, delta columns; ``progress`` and ``y_ref`` for the reference).
    reference : Reference
        Its reference (a path is drawn with its lane edges).
    out : Path
        The file to write; its suffix chooses the format.
    fps : int
        Frames per second of the animation, which plays in real time (:func:`frame_steps`).
    predictions : ndarray or None
        ``predictions.npz``'s ``positions``, shape (steps, p + 1, 2), m; None: no horizon.
    title : str
        The figure's title (default: the run's, :func:`~rmpc_cli.results.figures.run_title`).
    """
    check_request(out, fps)
    spec = run.spec
    ts = float(spec.controller.ts)
    steps = frame_steps(run.steps, ts, fps)
    if len(steps) > MAX_FRAMES:
        fits = max(FPS_RANGE[0], math.floor(MAX_FRAMES / (run.steps * ts)))
        raise AnimationError(f"--fps {fps}: {len(steps)} frames, more than {MAX_FRAMES}; use "
                             f"--fps {fits} or less for this {run.steps * ts:g} s run")
    if predictions is not None and len(predictions) != run.steps:
        raise AnimationError(f"predictions.npz has {len(predictions)} steps, the run "
                             f"{run.steps}: not this run's predictions")
    x, y, psi, delta = (run.column(c) for c in ("x", "y", "psi", "delta"))
    veh = spec.vehicle
    fig = Figure(figsize=(7.5, 4.8), layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title or run_title(run))
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    if reference.kind == "signal":
        ax.step(x, run.column("y_ref"), where="post", color="k", ls="--", lw=1.0,
                label="reference y_ref")
    else:
        drawing = reference.drawing(run.steps * ts, float(veh.speed))
        ax.plot(drawing.line[:, 0], drawing.line[:, 1], "k--", lw=1.0, label="path")
        edges = lane_edges(drawing.line, reference.lane_half_width)
        if edges is not None:
            for i, edge in enumerate(edges):
                ax.plot(edge[:, 0], edge[:, 1], color="0.45", lw=1.0,
                        label="lane edges" if i == 0 else None)
        for i, cones in enumerate(drawing.cones):
            ax.plot(cones[:, 0], cones[:, 1], "^", color="orange", ms=5,
                    label="cones" if i == 0 else None)
    (trail,) = ax.plot([], [], color="C0", lw=1.6, label="driven")
    (horizon,) = ax.plot([], [], "o-", color="C3", lw=1.2, ms=2.5, zorder=6,
                         label="predicted over the horizon")
    if predictions is None:
        horizon.set_label("_no horizon")  # an underscore label stays out of the legend
    patches = [Polygon(np.zeros((4, 2)), closed=True, fc="C0" if i == 0 else "k",
                       ec="k", lw=0.8, alpha=0.55 if i == 0 else 0.9, zorder=5)
               for i in range(5)]
    for patch in patches:
        ax.add_patch(patch)
    clock = ax.text(0.01, 0.98, "", transform=ax.transAxes, va="top", fontsize="small",
                    bbox={"fc": "white", "ec": "0.8", "alpha": 0.85})
    ax.legend(loc="lower right", fontsize="small")
    view = max(25.0, 2.5 * float(veh.speed) * ts * spec.controller.horizon)

    def draw(k: int) -> None:
        trail.set_data(x[:k + 1], y[:k + 1])
        if predictions is not None:
            horizon.set_data(predictions[k][:, 0], predictions[k][:, 1])
        for patch, shape in zip(patches, car_outline(x[k], y[k], psi[k], delta[k],
                                                     float(veh.lf), float(veh.lr),
                                                     float(veh.width)), strict=True):
            patch.set_xy(shape)
        ax.set_xlim(x[k] - 0.5 * view, x[k] + 0.5 * view)
        ax.set_ylim(y[k] - 0.3 * view, y[k] + 0.3 * view)
        clock.set_text(f"t = {k * ts:.2f} s   delta_f = {delta[k]:+.3f} rad   "
                       f"error = {run.column('error')[k]:+.3f} m")

    temp = out.with_name(f".{out.stem}.partial{os.getpid()}{out.suffix}")
    try:
        if out.suffix.lower() == ".gif":
            _write_gif(fig, canvas, temp, fps, steps, draw)
        else:
            writer = animation.FFMpegWriter(fps=fps)
            with writer.saving(fig, str(temp), dpi=DPI):
                for i, k in enumerate(steps):
                    draw(k)
                    writer.grab_frame()
                    if i == 0:
                        _hold_layout(fig)
        temp.replace(out)
    finally:
        with contextlib.suppress(FileNotFoundError):
            temp.unlink()
    return Written(out, len(steps))
