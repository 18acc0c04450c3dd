"""Every figure that applies to a scenario, and the thesis's whole figure set from the shipped
scenarios: what `needlejax figures` writes.

    from needlejax import runs, scenario
    runs.scenario_figures(scenario.load("scenarios/linear_stretch.toml"), "out/")
    runs.thesis_figures("thesis/")      # every thesis figure, and README.md listing them
"""

from pathlib import Path

from ..scenario import Scenario, load
from ._optimize import optimize_scenario
from ._plan import plan_scenario
from ._simulate import simulate_scenario

THESIS = {
    "identity_circle": {"tip_trace": "3.4"},
    "identity_double_bend": {"tip_trace": "3.5", "angle_curvature": "3.6"},
    "scale_stretched": {"tip_trace": "3.7", "angle_curvature": "3.9, 3.10"},
    "scale_compressed": {"tip_trace": "3.8", "angle_curvature": "3.9, 3.10"},
    "linear_stretch": {
        "tip_trace": "3.11", "angle_curvature": "3.12, 3.13", "needle_body": "3.14", "snapshots": "3.15",
    },
    "periodic_rigid": {"tip_trace": "3.16", "snapshots": "3.17", "tip_coordinates": "3.18"},
    "periodic_bevel": {"tip_trace": "3.19", "needle_body": "3.20, 3.23", "angle_curvature": "3.21, 3.22"},
    "plan_single_obstacle": {"tree": "4.1", "snapshots": "4.2"},
    "plan_two_obstacles_found": {"tree": "4.3", "snapshots": "4.4"},
    "plan_two_obstacles_blocked": {"tree": "4.5"},
    "plan_narrow_passage_found": {"tree": "4.6", "snapshots": "4.8"},
    "plan_narrow_passage_blocked": {"tree": "4.7"},
    "plan_complex_obstacle_found": {"tree": "4.9", "snapshots": "4.11"},
    "plan_complex_obstacle_not_found": {"tree": "4.10"},
}  # fmt: skip
"""Shipped scenario → figure kind → the thesis figures it corresponds to."""


def _save(fig, path: Path, dpi: int = 100) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def scenario_figures(scenario: Scenario, directory: str | Path, *, prefix: str = "") -> list[Path]:
    """Write every figure that applies to a scenario: with `[insertion]`, the rollout's (tip
    trace, tip coordinates, angles and curvatures, needle body and its curvature, insertion
    length, real-space snapshots and an animation of 41 frames or a frame a second); with `[workspace]` and `[target]`, the
    plan's (tree, snapshots, animation); with `[optimize]`, the optimizer's (history,
    landscape). A 3D scenario's are its rollout's 3D figures and animation
    (`plotting.spatial.save_simulation`).

    Args:
        scenario: a loaded scenario.
        directory: where to write; created if missing.
        prefix: put before every file name (`"linear_stretch_"`).

    Returns:
        The paths written.
    """
    import matplotlib.pyplot as plt  # here: importing plotting costs every command 0.45 s

    from .. import plotting

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    data = scenario.data
    psi, needle = scenario.tissue_map(), scenario.needle()
    if scenario.dimension == 3:  # 3D scenarios simulate only
        trajectory = simulate_scenario(scenario).trajectory()
        return plotting.spatial.save_simulation(trajectory, psi, needle, directory, prefix=prefix)
    if "insertion" in data:
        trajectory = simulate_scenario(scenario).trajectory()
        written += plotting.planar.save_simulation(trajectory, psi, needle, directory, prefix=prefix)
        written.append(_save(plotting.planar.tip_coordinates(trajectory), directory / f"{prefix}tip_coordinates.png"))
        t0, end = float(trajectory.t[0]), float(trajectory.t[-1])
        space = scenario.workspace() if "workspace" in data and "target" in data else None
        pauses = plotting.pauses(trajectory)
        times = [t0 + (end - t0) * k / 5 for k in range(6)]
        written.append(
            _save(
                plotting.snapshots_figure(trajectory, psi, space, times, pauses),
                directory / f"{prefix}snapshots.png",
                90,
            )
        )
        step = min(1.0, (end - t0) / 40)
        fig, update, count = plotting.planar.animated(trajectory, psi, space=space, pauses=pauses, step=step)
        written.append(plotting.write_gif(fig, update, count, directory / f"{prefix}insertion.gif"))
        plt.close(fig)
    elif "workspace" in data and "target" in data:
        run = plan_scenario(scenario)
        written += plotting.save_plan(run.plan, run.problem, run.edges(), run.path(), directory, prefix=prefix)
    if "optimize" in data:
        run = optimize_scenario(scenario)
        if len(run.history):
            figure = plotting.objective_figure(run.history, robust=run.robust)
            written.append(_save(figure, directory / f"{prefix}objective.png"))
        if run.insertion is not None:
            fig = plotting.landscape_figure(run.landscape(), run.result["entry"])
            written.append(_save(fig, directory / f"{prefix}landscape.png"))
    return written


def thesis_figures(directory: str | Path, scenarios: str | Path = "scenarios") -> list[Path]:
    """Regenerate the thesis's figure set (Chapters 3 and 4) from the shipped scenarios into
    one folder, with a `README.md` listing each file against the thesis figure it
    corresponds to.

    Args:
        directory: where to write; created if missing.
        scenarios: the folder of the shipped scenario files.

    Returns:
        The paths written, `README.md` last.
    """
    directory = Path(directory)
    written: list[Path] = []
    rows = []
    for stem, kinds in THESIS.items():
        paths = scenario_figures(load(Path(scenarios) / f"{stem}.toml"), directory, prefix=f"{stem}_")
        written += paths
        for kind, figure in kinds.items():
            rows.append(f"| {figure} | [`{stem}_{kind}.png`]({stem}_{kind}.png) | `{stem}.toml` |")
    text = "\n".join(
        [
            "# The thesis's figures, regenerated by needlejax",
            "",
            "`needlejax figures --thesis --out DIR` wrote these from the shipped scenarios. The thesis",
            "only draws the geometry of its Chapter 4 workspaces; each scenario file says how its",
            "obstacles were chosen. Every scenario's other figures and its animation are here too.",
            "",
            "| thesis figure | file | scenario |",
            "|---|---|---|",
            *rows,
            "",
        ]
    )
    readme = directory / "README.md"
    readme.write_text(text)
    return [*written, readme]
