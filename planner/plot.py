"""Pictures of a plan (matplotlib): the tip path against the screw path, joints, errors.

Three figures, each saved as a PNG file by :func:`save_plots`:

* ``path``: the tip positions in 3D (base frame, m) with the start and goal frames as
  triads and the ideal ScLERP screw path (:func:`planner.path.screw_path`, report eq. (1))
  for comparison;
* ``joints``: each planned joint along the plan (rad, or m for prismatic joints) with its
  lower and upper limits;
* ``errors``: position error (report eq. 8, m) and rotation error φ (eq. 9) per iteration,
  log scale, with the tolerances the plan ran with;
* ``clearance`` (for a plan that was collision-checked, ``plan.collision_checked``): the
  distance (m, coal) at each path configuration between the robot and each scene obstacle,
  between the robot's own links (the self-collision pairs), and their minimum, with the
  plan's ``collision_margin`` line and the closest pair named; the numbers are
  :func:`clearance_along`'s;
* ``timing`` (with a trajectory from :func:`planner.time_parameterize`): each joint's velocity
  and acceleration over time as a share of its limit (q̇ᵢ/vᵢ, q̈ᵢ/aᵢ), with the limits at ±1
  and the stops marked.

Figures are made with :class:`matplotlib.figure.Figure` and the Agg canvas (no pyplot, no
global backend change). Needs the ``[plot]`` extra (``pip install 'sclerp-planner[plot]'``).
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import InvalidOptionError, MissingExtraError
from planner.io import atomic_write
from planner.result import Plan

logger = logging.getLogger(__name__)

__all__ = [
    "save_plots",
    "path_figure",
    "joints_figure",
    "errors_figure",
    "clearance_figure",
    "clearance_along",
    "Clearance",
    "timing_figure",
    "FIGURES",
]

#: The figures :func:`save_plots` writes, by name, in order (``clearance`` only for a
#: collision-checked plan, ``timing`` only with a trajectory).
FIGURES = ("path", "joints", "errors")
TIMED_FIGURES = (*FIGURES, "timing")
ALL_FIGURES = (*FIGURES, "clearance", "timing")
#: The curve of the robot's own pairs in :class:`Clearance` ``by_body``.
SELF = "self-collision"

_PLOT_HINT = "pip install 'sclerp-planner[plot]'"
_PATH_COLOR = "#ff7f0e"
_SCREW_COLOR = "#2ca02c"
_AXIS_COLORS = ("#d62728", "#2ca02c", "#1f77b4")  # x red, y green, z blue


def check_extra() -> None:
    """Raise MissingExtraError now (naming the ``[plot]`` extra) if matplotlib is not installed."""
    if importlib.util.find_spec("matplotlib") is None:
        raise MissingExtraError(f"plots need matplotlib: {_PLOT_HINT}")


def _figure(width: float, height: float):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        raise MissingExtraError(f"plots need matplotlib: {_PLOT_HINT}") from err
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _check_plan(plan: Plan) -> None:
    if not isinstance(plan, Plan):
        raise InvalidOptionError(f"plan must be a planner.result.Plan, got {type(plan).__name__}")
    if len(plan.path) == 0:
        raise InvalidOptionError("the plan has an empty path: nothing to plot")


def _triad(ax, T: np.ndarray, scale: float, label: str) -> None:
    origin = T[:3, 3]
    for k, color in enumerate(_AXIS_COLORS):
        d = T[:3, k] * scale
        ax.quiver(*origin, *d, color=color, linewidth=1.8, arrow_length_ratio=0.15)
    ax.text(*(origin + 0.25 * scale * np.ones(3)), label, fontsize=10)


def path_figure(plan: Plan, *, screw_samples: int = 201):
    """The tip path in 3D with start and goal frames and the ideal screw path.

    Args:
        plan: the plan; ``plan.poses`` (m+1, 4, 4) and ``plan.goal`` in the base frame.
        screw_samples: points on the screw path.

    Returns:
        A matplotlib Figure.
    """
    _check_plan(plan)
    from planner.path import screw_path

    poses = np.asarray(plan.poses, dtype=float)
    tip = poses[:, :3, 3]
    screw = screw_path(poses[0], np.asarray(plan.goal, dtype=float), screw_samples)[:, :3, 3]
    fig = _figure(7.5, 6.5)
    ax = fig.add_subplot(projection="3d")
    ax.plot(*tip.T, color=_PATH_COLOR, linewidth=3.0, label=f"planned tip path ({plan.iterations} steps)")
    ax.plot(*screw.T, color=_SCREW_COLOR, linestyle="--", linewidth=1.8, label="ideal screw path (ScLERP)")
    ax.scatter(*tip[0], color="black", s=25, label="start")
    ax.scatter(*np.asarray(plan.goal)[:3, 3], color="purple", marker="*", s=80, label="goal")
    pts = np.vstack([tip, screw, np.asarray(plan.goal)[None, :3, 3]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = float(max(np.max(hi - lo), 0.02))
    _triad(ax, poses[0], 0.25 * span, "start")
    _triad(ax, np.asarray(plan.goal, dtype=float), 0.25 * span, "goal")
    center = 0.5 * (lo + hi)
    half = 0.6 * span
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(
        f"Tip path ({plan.status}; final error {plan.position_error:.2e} m, φ {plan.rotation_error:.2e})\n"
        "frames: x red, y green, z blue (base frame)"
    )
    ax.legend(loc="upper left", fontsize=9)
    return fig


def joints_figure(plan: Plan, robot: Any = None):
    """Each joint along the plan with its limits (from ``robot.lower``/``robot.upper``).

    Args:
        plan: the plan; ``plan.path`` is (m+1, n).
        robot: the robot, for limits and joint types; None draws no limits.

    Returns:
        A matplotlib Figure.
    """
    _check_plan(plan)
    path = np.asarray(plan.path, dtype=float)
    n = path.shape[1]
    lower = np.asarray(getattr(robot, "lower", np.full(n, np.inf)), dtype=float) if robot is not None else None
    upper = np.asarray(getattr(robot, "upper", np.full(n, np.inf)), dtype=float) if robot is not None else None
    types = tuple(getattr(robot, "joint_types", ())) or ("revolute",) * n
    cols = 2 if n > 3 else 1
    rows = int(np.ceil(n / cols))
    fig = _figure(5.0 * cols, 1.9 * rows + 0.8)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    steps = np.arange(len(path))
    for i in range(rows * cols):
        ax = axes[i // cols][i % cols]
        if i >= n:
            ax.set_visible(False)
            continue
        unit = "m" if i < len(types) and types[i] == "prismatic" else "rad"
        ax.plot(steps, path[:, i], color="#1f77b4", linewidth=1.8, label="joint value")
        if lower is not None and upper is not None:
            if np.isfinite(lower[i]):
                ax.axhline(lower[i], color="#d62728", linestyle="--", linewidth=1.2, label="lower limit")
            if np.isfinite(upper[i]):
                ax.axhline(upper[i], color="#9467bd", linestyle="--", linewidth=1.2, label="upper limit")
        name = plan.joint_names[i] if i < len(plan.joint_names) else f"joint {i}"
        ax.set_title(name, fontsize=10)
        ax.set_ylabel(f"[{unit}]")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(fontsize=8, loc="best")
    for c in range(cols):
        axes[rows - 1][c].set_xlabel("iteration")
    fig.suptitle(f"Joints along the plan ({len(path) - 1} steps) and their limits")
    return fig


def errors_figure(plan: Plan):
    """Position error (m, eq. 8) and rotation error φ (eq. 9) per iteration, log scale.

    Returns:
        A matplotlib Figure.
    """
    _check_plan(plan)
    steps = np.arange(len(plan.position_errors))
    fig = _figure(7.5, 5.5)
    ax_p, ax_r = fig.subplots(2, 1, sharex=True)
    floor = 1e-16  # log scale: exact zeros are drawn at this floor
    ax_p.semilogy(
        steps,
        np.maximum(np.asarray(plan.position_errors, float), floor),
        color="#1f77b4",
        linewidth=1.8,
        label="‖p − p_goal‖",
    )
    ax_r.semilogy(
        steps,
        np.maximum(np.asarray(plan.rotation_errors, float), floor),
        color="#d62728",
        linewidth=1.8,
        label="φ(Q, Q_goal)",
    )
    tol_p = plan.options.get("position_tolerance") if isinstance(plan.options, dict) else None
    tol_r = plan.options.get("rotation_tolerance") if isinstance(plan.options, dict) else None
    if isinstance(tol_p, (int, float)) and tol_p > 0:
        ax_p.axhline(tol_p, color="gray", linestyle="--", label=f"tolerance {tol_p:g} m")
    if isinstance(tol_r, (int, float)) and tol_r > 0:
        ax_r.axhline(tol_r, color="gray", linestyle="--", label=f"tolerance {tol_r:g}")
    ax_p.set_ylabel("position error [m]")
    ax_r.set_ylabel("rotation error φ [–]")
    ax_r.set_xlabel("iteration")
    for ax in (ax_p, ax_r):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=9, loc="upper right")
    ax_p.set_title(f"Convergence ({plan.status}, {plan.iterations} iterations, {plan.mode} mode)")
    return fig


def timing_figure(trajectory: Any, *, samples: int = 2000):
    """Each joint's velocity and acceleration over time as a share of its limit (q̇ᵢ/vᵢ, q̈ᵢ/aᵢ).

    Args:
        trajectory: a :class:`~planner.trajectory.Trajectory` with ``limits`` (from
            :func:`planner.time_parameterize`, or a CSV file).
        samples: times drawn (evenly over the duration, through ``trajectory.sample``).

    Returns:
        A matplotlib Figure: two panels sharing the time axis (s), the limits at ±1, the
        trajectory's stops as vertical lines.

    Raises:
        InvalidOptionError: not a trajectory, or one without limits.
    """
    limits = getattr(trajectory, "limits", None)
    if not hasattr(trajectory, "sample") or limits is None:
        raise InvalidOptionError("the timing figure needs a Trajectory with limits (from planner.time_parameterize)")
    t = np.linspace(0.0, trajectory.duration, max(int(samples), 2))
    _, qd, qdd = trajectory.sample(t)
    fig = _figure(8.5, 6.5)
    ax_v, ax_a = fig.subplots(2, 1, sharex=True)
    colors = [f"C{i}" for i in range(len(trajectory.joint_names))]
    for i, name in enumerate(trajectory.joint_names):
        ax_v.plot(t, qd[:, i] / limits.velocity[i], color=colors[i], linewidth=1.4, label=name)
        ax_a.plot(t, qdd[:, i] / limits.acceleration[i], color=colors[i], linewidth=1.4, label=name)
    for ax, kind, values, sources in (
        (ax_v, "velocity", limits.velocity, limits.velocity_source),
        (ax_a, "acceleration", limits.acceleration, limits.acceleration_source),
    ):
        for bound in (-1.0, 1.0):
            ax.axhline(bound, color="#d62728", linestyle="--", linewidth=1.2, label="limit" if bound > 0 else None)
        for stop in getattr(trajectory, "stops", ()):
            ax.axvline(stop, color="gray", linestyle=":", linewidth=1.0)
        ax.set_ylim(-1.15, 1.15)
        ax.grid(True, alpha=0.3)
        unit = "rad/s" if kind == "velocity" else "rad/s²"
        spread = f"{np.min(values):.3g}–{np.max(values):.3g}" if np.ptp(values) > 0 else f"{values[0]:.3g}"
        ax.set_ylabel(f"{kind} / limit\n(limits {spread} {unit}; {', '.join(sorted(set(sources)))})")
    ax_a.set_xlabel("time [s]")
    ax_v.legend(fontsize=7, loc="upper right", ncol=2)
    peak_v = float(np.max(np.abs(qd) / limits.velocity))
    peak_a = float(np.max(np.abs(qdd) / limits.acceleration))
    ax_v.set_title(f"Timed trajectory: {trajectory.duration:.3f} s; peak |q̇|/v {peak_v:.3f}, peak |q̈|/a {peak_a:.3f}")
    return fig


@dataclass(frozen=True)
class Clearance:
    """Distances along a plan: at each of its path configurations (m+1 rows), from coal.

    Attributes:
        distance: (m+1,) smallest distance [m] over all checked pairs at each row (negative:
            penetration).
        pairs: (m+1,) the (body_a, body_b) names at each row's smallest distance.
        by_body: smallest distance [m] (m+1,) per scene obstacle (robot links against it), and
            per :data:`SELF` (the robot's self-collision pairs), in the scene's order.
        margin: the plan's ``collision_margin`` [m] (nan when the plan does not record one).
        obstacles: the obstacle names checked.
        self_collision: whether the self-collision pairs were checked.
    """

    distance: np.ndarray
    pairs: tuple[tuple[str, str], ...]
    by_body: dict[str, np.ndarray]
    margin: float
    obstacles: tuple[str, ...]
    self_collision: bool

    @property
    def index(self) -> int:
        """The path row of the smallest distance."""
        return int(np.argmin(self.distance))

    @property
    def min_distance(self) -> float:
        """The smallest distance over the path's rows [m]."""
        return float(self.distance[self.index])

    @property
    def closest_pair(self) -> tuple[str, str]:
        """The pair at :attr:`min_distance`."""
        return self.pairs[self.index]


def clearance_along(plan: Plan, robot: Any, scene: Any = None) -> Clearance:
    """Distances at each configuration of ``plan.path``: robot–obstacle and robot–robot pairs.

    Uses a fresh ``robot.collision_model.checker(scene, self_collision)`` (the plan's own
    ``self_collision`` option, default True): the pairs the planner checked.

    Args:
        plan: the plan.
        robot: its :class:`planner.Robot` (with collision geometry).
        scene: the :class:`planner.Scene` it was planned in, or None (self-collision only).

    Raises:
        InvalidOptionError: an empty plan, a robot without a collision model, or a checker with
            no pairs (nothing to measure).
    """
    _check_plan(plan)
    model = getattr(robot, "collision_model", None)
    if model is None or not getattr(model, "has_geometry", False):
        raise InvalidOptionError(f"robot {getattr(robot, 'name', robot)!r} has no collision geometry to measure")
    options = plan.options if isinstance(plan.options, dict) else {}
    self_collision = bool(options.get("self_collision", True))
    checker = model.checker(scene, self_collision=self_collision)
    if checker.n_pairs == 0:
        raise InvalidOptionError("no collision pairs to measure (no scene and self-collision off)")
    obstacles = tuple(checker.scene_names)
    names = checker.pair_names
    groups: dict[str, np.ndarray] = {}
    for label in (*obstacles, SELF):
        which = [i for i, (_, b) in enumerate(names) if (b == label if label != SELF else b not in obstacles)]
        if which:
            groups[label] = np.array(which, dtype=int)
    path = np.asarray(plan.path, dtype=float)
    distance = np.empty(len(path))
    by_body = {label: np.empty(len(path)) for label in groups}
    pairs = []
    for k, q in enumerate(path):
        d = np.asarray(checker.distances(q).distance, dtype=float)
        i = int(np.argmin(d))
        distance[k] = d[i]
        pairs.append(tuple(names[i]))
        for label, which in groups.items():
            by_body[label][k] = d[which].min()
    margin = options.get("collision_margin")
    margin = float(margin) if isinstance(margin, (int, float)) and not isinstance(margin, bool) else math.nan
    for a in (distance, *by_body.values()):
        a.setflags(write=False)
    return Clearance(distance, tuple(pairs), by_body, margin, obstacles, self_collision)


def clearance_figure(plan: Plan, robot: Any, scene: Any = None, clearance: Clearance | None = None):
    """The distance to each obstacle and between the robot's links along the plan, with the margin.

    Args:
        plan: a collision-checked plan.
        robot: its robot.
        scene: the scene it was planned in (None: self-collision only).
        clearance: the numbers, if already computed (:func:`clearance_along`).

    Returns:
        A matplotlib Figure: distance [m] per path row, one line per obstacle and one for the
        self-collision pairs, the minimum over all of them thick, the margin and zero lines,
        the closest row marked and its pair named.
    """
    c = clearance if clearance is not None else clearance_along(plan, robot, scene)
    steps = np.arange(len(c.distance))
    fig = _figure(8.0, 5.0)
    ax = fig.add_subplot()
    # the minimum as a wide grey band under the curves (it coincides with one of them)
    ax.plot(steps, c.distance, color="black", linewidth=6.0, alpha=0.25, label="minimum (all checked pairs)")
    for k, (label, values) in enumerate(c.by_body.items()):
        name = label if label == SELF else f"to {label}"
        ax.plot(steps, values, color=f"C{k % 10}", linewidth=1.6, label=name)
    if np.isfinite(c.margin):
        ax.axhline(c.margin, color="#d62728", linestyle="--", linewidth=1.3, label=f"margin {c.margin:g} m")
    ax.axhline(0.0, color="gray", linewidth=1.0)
    a, b = c.closest_pair
    ax.scatter([c.index], [c.min_distance], color="#d62728", s=45, zorder=5)
    ax.annotate(
        f"{c.min_distance:.4g} m at step {c.index}\n{a} – {b}",
        (c.index, c.min_distance),
        xytext=(-12 if c.index > 0.5 * steps[-1] else 12, 18),
        textcoords="offset points",
        ha="right" if c.index > 0.5 * steps[-1] else "left",
        fontsize=9,
        arrowprops={"arrowstyle": "-", "color": "gray"},
    )
    ax.set_xlabel("iteration (path configuration)")
    ax.set_ylabel("distance [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    what = [f"{len(c.obstacles)} obstacle{'s' if len(c.obstacles) != 1 else ''}"] if c.obstacles else []
    what.append("self-collision" if c.self_collision else "no self-collision")
    title = f"Clearance along the plan ({', '.join(what)})\nmin {c.min_distance:.4g} m: {a} – {b}"
    recorded = float(plan.min_clearance)
    if np.isfinite(recorded) and recorded < c.min_distance - 1e-6:
        title += f"\nthe plan recorded {recorded:.4g} m ({' – '.join(plan.closest_pair)}): pass the plan's scene"
    ax.set_title(title, fontsize=10)
    return fig


def output_paths(out: str | os.PathLike, timed: bool = False, clearance: bool = False) -> dict[str, Path]:
    """The PNG file of each figure for ``out`` (a ``.png`` name stem or a folder), by figure name."""
    out = Path(out)
    names = tuple(
        n for n in ALL_FIGURES if n in FIGURES or (n == "timing" and timed) or (n == "clearance" and clearance)
    )
    if out.suffix.lower() == ".png":
        return {name: out.with_name(f"{out.stem}_{name}.png") for name in names}
    if out.suffix and not out.is_dir():
        raise InvalidOptionError(f"plot output {str(out)!r} must be a .png file name or a folder")
    return {name: out / f"{name}.png" for name in names}


def _save(fig, path: Path) -> None:
    atomic_write(path, lambda f: fig.savefig(f, format="png"), what="plot", make_parents=True)


def save_plots(plan: Plan, robot: Any, out: str | os.PathLike, trajectory: Any = None, scene: Any = None) -> list[Path]:
    """Save the path, joints and errors figures of ``plan`` (and the clearance and timing ones) as PNG files.

    Args:
        plan: the plan.
        robot: the robot (joint limits and types for the joints figure); may be None.
        out: a ``.png`` file name, used as a stem (``out.png`` → ``out_path.png``,
            ``out_joints.png``, ``out_errors.png``), or a folder (``path.png``, ``joints.png``,
            ``errors.png`` inside it; created if missing).
        trajectory: the plan's :class:`~planner.trajectory.Trajectory`: also the ``timing``
            figure (``out_timing.png`` or ``timing.png``).
        scene: the :class:`planner.Scene` the plan was made in: its obstacles are measured in
            the ``clearance`` figure (``out_clearance.png`` or ``clearance.png``), written when
            ``plan.collision_checked`` and ``robot`` has collision geometry.

    Returns:
        The files written, in :data:`FIGURES` order, then ``clearance``, then ``timing`` (each
        written atomically).

    Raises:
        MissingExtraError: matplotlib is not installed (``pip install 'sclerp-planner[plot]'``).
        InvalidOptionError: ``out`` is neither a .png name nor a folder, or the plan is empty.
    """
    _check_plan(plan)
    model = getattr(robot, "collision_model", None) if plan.collision_checked and robot is not None else None
    checked = model is not None and bool(getattr(model, "has_geometry", False))
    targets = output_paths(out, timed=trajectory is not None, clearance=checked)
    makers = {
        "path": lambda: path_figure(plan),
        "joints": lambda: joints_figure(plan, robot),
        "errors": lambda: errors_figure(plan),
        "clearance": lambda: clearance_figure(plan, robot, scene),
        "timing": lambda: timing_figure(trajectory),
    }
    written = []
    for name in targets:
        fig = makers[name]()
        _save(fig, targets[name])
        written.append(targets[name])
        logger.info("wrote %s (%d bytes)", targets[name], targets[name].stat().st_size)
    return written
