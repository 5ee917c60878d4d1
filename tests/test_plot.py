"""Plots: real PNG files with content, and figures that show the plan's own numbers."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from planner.errors import InvalidOptionError, MissingExtraError
from planner.plan import plan as make_plan
from planner.robot import Robot

pytest.importorskip("matplotlib", reason="the plot tests need the [plot] extra: pip install 'sclerp-planner[plot]'")
from matplotlib import colors as mcolors  # noqa: E402
from matplotlib import image as mimage  # noqa: E402

from planner import plot  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


@pytest.fixture(scope="module")
def baxter_plan(baxter):
    q0 = np.clip(np.array([0.3, -0.5, -0.5, 1.2, 0.3, 0.8, 0.2]), baxter.lower, baxter.upper)
    goal = baxter.fk(q0 + np.array([0.4, 0.3, 0.3, -0.4, 0.3, -0.3, 0.4]))
    result = make_plan(baxter, q0, goal, mode="default")
    assert result.converged, result.message
    return result


@pytest.fixture(scope="module")
def written(baxter, baxter_plan, tmp_path_factory):
    out = tmp_path_factory.mktemp("plots") / "run.png"
    return plot.save_plots(baxter_plan, baxter, out)


def _pixels_near(img: np.ndarray, color: str, tol: float = 0.12) -> int:
    rgb = np.asarray(mcolors.to_rgb(color))
    return int(np.sum(np.all(np.abs(img[..., :3] - rgb) < tol, axis=-1)))


def test_files_are_real_pngs_with_content(written):
    # (the plan was checked for self-collision: the clearance figure too)
    assert [p.name for p in written] == ["run_path.png", "run_joints.png", "run_errors.png", "run_clearance.png"]
    for path in written:
        assert path.read_bytes()[:8] == PNG_MAGIC
        img = mimage.imread(path)  # floats in [0, 1], (h, w, 3 or 4)
        h, w = img.shape[:2]
        assert h >= 400 and w >= 600, (path.name, img.shape)
        non_white = np.mean(np.any(img[..., :3] < 0.9, axis=-1))
        assert 0.02 < non_white < 0.9, (path.name, non_white)
    assert sorted(p.name for p in written[0].parent.iterdir()) == sorted(p.name for p in written)  # no temp files


def test_path_png_shows_both_paths(written):
    img = mimage.imread(written[0])
    assert _pixels_near(img, plot._PATH_COLOR) > 200  # the orange planned path
    assert _pixels_near(img, plot._SCREW_COLOR) > 50  # the green dashed screw path (and y axes of the triads)
    assert _pixels_near(img, "#d62728") > 30  # x axes of the triads


def test_path_figure_data(baxter_plan):
    fig = plot.path_figure(baxter_plan)
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert any("planned tip path" in s for s in labels) and any("screw path" in s for s in labels)
    tip = next(line for line in ax.get_lines() if "planned" in line.get_label())
    x, y, z = tip.get_data_3d()
    np.testing.assert_allclose(np.c_[x, y, z], baxter_plan.poses[:, :3, 3])
    screw = next(line for line in ax.get_lines() if "screw" in line.get_label())
    sx, sy, sz = screw.get_data_3d()
    # the screw path starts at the start and ends at the goal position
    np.testing.assert_allclose([sx[0], sy[0], sz[0]], baxter_plan.poses[0, :3, 3], atol=1e-12)
    np.testing.assert_allclose([sx[-1], sy[-1], sz[-1]], baxter_plan.goal[:3, 3], atol=1e-9)
    assert ax.get_xlabel() == "x [m]" and ax.get_zlabel() == "z [m]"


def test_joints_figure_draws_limits(baxter, baxter_plan):
    fig = plot.joints_figure(baxter_plan, baxter)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == list(baxter.joint_names)
    for i, ax in enumerate(axes):
        lines = ax.get_lines()
        np.testing.assert_allclose(lines[0].get_ydata(), baxter_plan.path[:, i])
        limits = sorted(float(line.get_ydata()[0]) for line in lines[1:])
        np.testing.assert_allclose(limits, [baxter.lower[i], baxter.upper[i]])
        assert ax.get_ylabel() == "[rad]"


def test_errors_figure_is_log_scale_with_tolerances(baxter_plan):
    fig = plot.errors_figure(baxter_plan)
    ax_p, ax_r = fig.axes
    assert ax_p.get_yscale() == "log" and ax_r.get_yscale() == "log"
    np.testing.assert_allclose(ax_p.get_lines()[0].get_ydata(), baxter_plan.position_errors)
    np.testing.assert_allclose(ax_r.get_lines()[0].get_ydata(), baxter_plan.rotation_errors)
    assert ax_p.get_lines()[1].get_ydata()[0] == baxter_plan.options["position_tolerance"]
    assert "[m]" in ax_p.get_ylabel()


def test_folder_output_and_errors(baxter, baxter_plan, tmp_path, monkeypatch):
    files = plot.save_plots(baxter_plan, None, tmp_path / "figs")
    assert [p.name for p in files] == ["path.png", "joints.png", "errors.png"]
    assert all(p.parent == tmp_path / "figs" and p.stat().st_size > 10_000 for p in files)
    umask = os.umask(0o022)
    os.umask(umask)
    assert all((p.stat().st_mode & 0o777) == 0o666 & ~umask for p in files)
    with pytest.raises(InvalidOptionError, match=r"'.*out\.jpg' must be a \.png file name or a folder"):
        plot.save_plots(baxter_plan, baxter, tmp_path / "out.jpg")
    with pytest.raises(InvalidOptionError, match="must be a planner.result.Plan"):
        plot.save_plots({"path": []}, baxter, tmp_path / "x.png")
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'sclerp-planner\[plot\]'"):
        plot.save_plots(baxter_plan, baxter, tmp_path / "y.png")
