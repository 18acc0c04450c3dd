"""The figures, the animation, `needlejax figures`, the notebooks' hygiene and the docs build:
each checked for what it shows, not just that it returns."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from command import run  # noqa: E402
from PIL import Image  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax import plotting, runs, scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def trajectory():
    """The thesis's periodic-bevel rollout (3.4.4.2): 4 s at 10 cm/s."""
    return runs.simulate_scenario(scenario.load(ROOT / "scenarios" / "periodic_bevel.toml")).trajectory()


@pytest.fixture(scope="module")
def planned():
    return runs.plan_scenario(scenario.load(ROOT / "scenarios" / "plan_single_obstacle.toml"))


def _labels_have_units(ax):
    """Both labels name a unit; an x label may be left to the panel below (shared axes)."""
    labels = [ax.get_ylabel()] + (
        [ax.get_xlabel()] if ax.get_xlabel() or not ax.get_shared_x_axes().get_siblings(ax)[1:] else []
    )
    for label in labels:
        assert "(" in label and label.endswith(")"), label


def _contains(ax, xy):
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 <= xy[:, 0].min() and xy[:, 0].max() <= x1 and y0 <= xy[:, 1].min() and xy[:, 1].max() <= y1


@pytest.mark.slow
def test_rollout_figures_show_the_rollout(trajectory):
    valid = np.asarray(trajectory.valid)
    fig = plotting.planar.tip_trace(trajectory)
    for ax, q in zip(fig.axes, (trajectory.canonical, trajectory.real), strict=True):
        _labels_have_units(ax)
        _contains(ax, np.asarray(q)[valid, :2])
        assert len(ax.lines) == 3  # the trace, the entry, the tip
        np.testing.assert_allclose(ax.lines[0].get_xydata(), np.asarray(q)[valid, :2])
    for make, panels in (
        (plotting.planar.curvature_figure, 2),
        (plotting.planar.tip_coordinates, 2),
        (lambda tr: plotting.insertion_length_figure(tr, 10.0), 2),
        (plotting.planar.body_figure, 3),
    ):
        fig = make(trajectory)
        assert len(fig.axes) == panels
        for ax in fig.axes:
            _labels_have_units(ax)
            assert ax.lines
        plt.close(fig)
    fig = plotting.planar.body_figure(trajectory)
    body = np.asarray(trajectory.body)[valid]
    _contains(fig.axes[1], body)
    arc = fig.axes[2].lines[0].get_xdata()
    assert arc[-1] == pytest.approx(np.sum(np.hypot(*np.diff(body, axis=0).T)))  # curvature along the whole body
    psi = nj.PeriodicStretch(0.2, 2.0)
    fig = plotting.planar.body_figure(trajectory, psi, 2.0)  # half way: the body inserted by then, in the tissue then
    real = fig.axes[1].lines[0].get_xydata()
    tip = np.asarray(psi(trajectory.canonical[np.searchsorted(np.asarray(trajectory.t), 2.0), :2], 2.0))
    np.testing.assert_allclose(real[-1], tip, atol=1e-9)
    assert len(fig.axes) == 2 and "t = 2 s" in fig.axes[1].get_title()
    plt.close("all")


@pytest.mark.slow
def test_the_3d_tip_trace_draws_the_workspace_where_the_tissue_has_moved_it():
    space = nj.spatial_workspace(
        [-10.0, -6.0, -6.0, 8.0, 6.0, 8.0], [{"center": [0.0, 3.0, 4.0], "radius": 1.0}],
        [{"a": [-2.0, -6.0, 1.0], "b": [-2.0, 6.0, 1.0], "radius": 0.5}], {"center": [3.0, 1.5, 2.5], "radius": 0.5},
    )  # fmt: skip
    psi = nj.Breathing(1.5, math.pi / 2, 10.0)
    needle = nj.spatial.Needle(0.0468, 1.0)
    entry = nj.spatial.entry_state([-8.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    trajectory = nj.simulate(psi, needle, nj.spatial.controls([(0.0, 0.0, 5.0)]), entry, solver=nj.FixedStep(8))
    fig = plotting.spatial.tip_trace(trajectory, psi=psi, space=space)
    end = float(trajectory.t[-1])
    for column, ax in enumerate(fig.axes):
        wireframes = ax.collections[2:]  # after the entry and end markers: target, sphere, capsule
        assert len(wireframes) == 3
        labels = [text.get_text() for text in ax.get_legend().get_texts()]
        assert ("target" if column == 0 else f"target at t = {end:.3g} s") in labels
    with pytest.raises(ValueError, match="psi"):
        plotting.spatial.tip_trace(trajectory, space=space)
    plt.close("all")
    # The wireframes: a sphere's points at its radius, a tube's at its radius from the axis.
    sphere = plotting.spatial._sphere_grid([1.0, 2.0, 3.0], 0.5).reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(sphere - [1.0, 2.0, 3.0], axis=1), 0.5, rtol=1e-12)
    tube = plotting.spatial._tube_grid([0.0, 0.0, 0.0], [0.0, 0.0, 4.0], 0.25).reshape(-1, 3)
    np.testing.assert_allclose(np.hypot(tube[:, 0], tube[:, 1]), 0.25, rtol=1e-12)
    assert tube[:, 2].min() == 0.0 and tube[:, 2].max() == 4.0


@pytest.mark.slow
def test_3d_figures_show_the_3d_rollout(tmp_path):
    """Both traces in equal-aspect 3D axes, bodies ending at the real tip, curvature against κ,
    and an animation whose lattice moves with the tissue."""
    loaded = scenario.load(ROOT / "scenarios" / "3d_breathing.toml")
    psi, needle, controls, entry, t0 = loaded.problem()
    trajectory = jax.jit(lambda: nj.simulate(psi, needle, controls, entry, t0, solver=nj.FixedStep(20)))()
    fig = plotting.spatial.tip_trace(trajectory)
    valid = np.asarray(trajectory.valid)
    for ax, points in zip(fig.axes, (trajectory.position, trajectory.real_position), strict=True):
        np.testing.assert_allclose(np.asarray(ax.lines[0].get_data_3d()).T, np.asarray(points)[valid])
        spans = [np.ptp(limits) for limits in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
        np.testing.assert_allclose(spans, spans[0])  # equal aspect
        assert all("(cm)" in label for label in (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()))
    fig = plotting.spatial.body_figure(trajectory, psi, [float(trajectory.t[-1])])
    body = np.asarray(fig.axes[0].lines[1].get_data_3d()).T
    np.testing.assert_allclose(body[-1], np.asarray(trajectory.real_position)[valid][-1], atol=1e-9)
    fig = plotting.spatial.curvature_figure(trajectory, 0.0468)
    assert len(fig.axes) == 4 and all(ax.get_ylabel().endswith("(1/cm)") for ax in fig.axes)
    assert len(plotting.pauses(trajectory)) == 1  # the quarter roll's 0.25 s pause
    start, end = plotting.pauses(trajectory)[0]
    assert (start, end) == pytest.approx((6.0, 6.25))
    plt.close("all")
    written = plotting.spatial.save_simulation(trajectory, psi, needle, tmp_path)
    assert [p.name for p in written] == ["tip_trace.png", "needle_body.png", "curvature_torsion.png", "insertion.gif"]
    with Image.open(tmp_path / "insertion.gif") as gif:
        assert gif.n_frames == 40 and gif.size == (650, 650)
        first = np.asarray(gif.convert("RGB"))
        gif.seek(10)
        assert np.any(np.asarray(gif.convert("RGB")) != first)  # the tissue and needle move


@pytest.mark.slow
def test_snapshots_fill_their_panels_and_move_with_the_tissue(planned):
    path = nj.planning.plan_path(planned.plan, planned.problem, config=planned.config)
    reach = float(planned.plan.reach_time)
    fig = plotting.snapshots_figure(
        path,
        planned.problem.tissue,
        planned.problem.workspace,
        [0.0, 12.0, 24.0, 36.0, reach],
        entry=planned.problem.entry,
    )
    assert len(fig.axes) == 6  # five times respaced to fill two rows of three: no empty panel
    times = [float(ax.get_title().split("=")[1].split("s")[0]) for ax in fig.axes]
    np.testing.assert_allclose(times, np.linspace(0.0, reach, 6), atol=0.05)
    limits = {(ax.get_xlim(), ax.get_ylim()) for ax in fig.axes}
    assert len(limits) == 1  # shared axes
    assert len(fig.legends) == 1 and not any(ax.get_legend() for ax in fig.axes)
    last = fig.axes[-1]
    needle = [line for line in last.lines if line.get_label() == "needle"][0].get_xydata()
    tip = np.asarray(planned.problem.tissue(jnp.asarray(planned.plan.final_canonical[:2]), reach))
    np.testing.assert_allclose(needle[-1], tip, atol=1e-6)  # the body ends at the tip, in real space
    assert len(last.patches) == 1  # the obstacle
    _labels_have_units(fig.axes[3])
    plt.close(fig)


@pytest.mark.slow
def test_tree_and_optimizer_figures(planned):
    fig = plotting.tree_figure(planned.plan, planned.problem, planned.edges())
    ax = fig.axes[0]
    _labels_have_units(ax)
    assert len(ax.lines) > int(planned.plan.tree.count)  # every edge, then the plan over it
    _contains(ax, np.asarray(planned.plan.tree.canonical)[: int(planned.plan.tree.count), :2])
    plt.close(fig)
    fig = plotting.objective_figure(np.geomspace(10.0, 1e-6, 50))
    assert fig.axes[0].get_yscale() == "log" and len(fig.axes[0].lines[0].get_xdata()) == 50
    _labels_have_units(fig.axes[0])
    plt.close(fig)


@pytest.mark.slow
def test_the_animation_is_readable_and_fast_to_write(planned, tmp_path):
    path = nj.planning.plan_path(planned.plan, planned.problem, config=planned.config)
    reach = float(planned.plan.reach_time)
    fig, update, count = plotting.planar.animated(path, planned.problem.tissue, space=planned.problem.workspace)
    assert count == int(np.ceil(reach)) + 1  # a frame a second of tissue time, and the end
    update(count - 1)
    assert fig.axes[0].get_title() == f"t = {reach:.1f} s"
    written = plotting.write_gif(fig, update, count, tmp_path / "insertion.gif")
    plt.close(fig)
    gif = Image.open(written)
    assert gif.n_frames == count and max(gif.size) >= 600


def _frames(path):
    with Image.open(path) as gif:
        frames = []
        for k in range(gif.n_frames):
            gif.seek(k)
            frames.append(np.asarray(gif.convert("RGB")).astype(int))
        return np.stack(frames)


@pytest.mark.slow
@pytest.mark.parametrize("dimension", [2, 3])
def test_an_animation_drawn_once_shows_the_frames_of_a_full_draw(trajectory, dimension, tmp_path):
    """`write_gif` draws the still parts once when `update` returns what it moves: each frame
    must be what drawing the whole figure gives, titles and legends included: up to the
    palette, the order in which a 3D axes stacks overlapping lines, and what shows through a
    legend's translucent frame (the still background, not the moving crosses)."""
    if dimension == 2:
        psi, path = nj.PeriodicStretch(0.2, 2.0), trajectory

        def build():
            return plotting.planar.animated(path, psi, step=0.5)
    else:
        psi, needle, controls, entry, t0 = scenario.load(ROOT / "scenarios" / "3d_breathing.toml").problem()
        path = nj.simulate(psi, needle, controls, entry, t0, solver=nj.FixedStep(32))

        def build():
            return plotting.spatial.animated(path, psi, frames=12)

    fig, update, count = build()
    assert all(artist.figure is fig for artist in update(1))  # what it moved, for write_gif
    drawn_once = _frames(plotting.write_gif(fig, update, count, tmp_path / "once.gif"))
    assert not any(artist.get_animated() for artist in fig.findobj())  # the figure draws as before
    box = fig.axes[0].get_legend() or fig.legends[0]  # in the axes, or under them
    x0, y0, x1, y1 = box.get_window_extent().padded(3).extents
    plt.close(fig)
    fig, update, count = build()
    full = _frames(plotting.write_gif(fig, lambda k: update(k) and None, count, tmp_path / "full.gif"))
    plt.close(fig)
    assert drawn_once.shape == full.shape and len(full) == count
    assert np.any(full[-1] != full[0])  # it moves
    differs = np.abs(drawn_once - full).sum(axis=-1) > 150  # of 765: past what two palettes differ by
    height = full.shape[1]
    legend = np.zeros(full.shape[1:3], bool)
    legend[int(height - y1) : int(height - y0) + 1, int(x0) : int(x1) + 1] = True
    # A missing title or tip is hundreds of pixels; the palette moves a few dozen.
    assert differs[:, ~legend].sum(axis=1).max() < 100, differs[:, ~legend].sum(axis=1)
    assert differs[:, legend].mean(axis=1).max() < 0.2


@pytest.mark.slow
def test_a_plan_not_found_still_gets_its_figures(tmp_path):
    """No path to draw: the tree, and the tissue and workspace moving for four periods."""
    run_ = runs.plan_scenario(scenario.load(ROOT / "scenarios" / "plan_narrow_passage_blocked.toml"))
    assert not bool(run_.plan.found) and run_.path() is None
    written = plotting.save_plan(run_.plan, run_.problem, run_.edges(), None, tmp_path, period=12.0)
    assert {p.name for p in written} == {"tree.png", "snapshots.png", "insertion.gif"}
    gif = Image.open(tmp_path / "insertion.gif")
    assert gif.n_frames == 4 * 12 + 1  # a frame a second of tissue time, and the end


@pytest.mark.slow
def test_figures_command_writes_every_figure(tmp_path):
    result = run("figures", ROOT / "scenarios" / "linear_stretch.toml", "--out", tmp_path)
    assert result.returncode == 0, result.stderr
    names = {p.name for p in tmp_path.iterdir()}
    pngs = {"tip_trace", "tip_coordinates", "angle_curvature", "needle_body", "insertion_length", "snapshots"}
    assert {f"{n}.png" for n in pngs} | {"insertion.gif"} == names
    for name in names:
        image = Image.open(tmp_path / name)
        image.verify()
        assert (tmp_path / name).stat().st_size > 10_000
    gif = Image.open(tmp_path / "insertion.gif")
    assert gif.n_frames == 41 and gif.size == (650, 650)  # 2 s in 40 steps, and the end
    assert {Path(line).name for line in result.stdout.split()} == names


def test_figures_command_needs_a_scenario_or_thesis(tmp_path):
    assert run("figures", "--out", tmp_path).returncode == 2
    assert run("figures", ROOT / "scenarios" / "linear_stretch.toml", "--thesis", "--out", tmp_path).returncode == 2


def test_the_thesis_table_names_shipped_scenarios_and_figure_kinds():
    from needlejax.runs import THESIS

    kinds = {"tip_trace", "tip_coordinates", "angle_curvature", "needle_body", "snapshots", "tree"}
    figures = [f.strip() for k in THESIS.values() for v in k.values() for f in v.split(",")]
    for stem, table in THESIS.items():
        assert (ROOT / "scenarios" / f"{stem}.toml").exists() and set(table) <= kinds
    # Every numbered figure of the thesis's Chapters 3 (3.4-3.23) and 4 (4.1-4.11), once.
    expected = [f"3.{i}" for i in range(4, 24)] + [f"4.{i}" for i in range(1, 12)]
    assert sorted(set(figures), key=lambda f: tuple(map(int, f.split(".")))) == expected


def test_notebooks_are_committed_without_outputs():
    notebooks = sorted((ROOT / "notebooks").glob("*.ipynb"))
    assert [p.stem[:2] for p in notebooks] == ["01", "02", "03", "04", "05", "06"]
    for path in notebooks:
        for cell in json.loads(path.read_text())["cells"]:
            if cell["cell_type"] == "code":
                assert cell["outputs"] == [] and cell["execution_count"] is None, path.name


@pytest.mark.slow
def test_the_documentation_builds_strictly(tmp_path):
    """Every docstring the API reference renders, every page and link; the notebooks are
    converted but not executed here (nbmake runs them, once)."""
    env = {**os.environ, "NEEDLEJAX_DOCS_EXECUTE": "false", "NO_MKDOCS_2_WARNING": "1"}
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    assert "optimize_insertion" in api and "PlanningProblem" in api
    assert (tmp_path / "site" / "notebooks" / "03_gradients_and_entry_choice" / "index.html").exists()
