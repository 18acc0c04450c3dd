"""A validated scenario, and the library objects it builds: the map, the needle, the
controls and entry, the planning problem and the planner's settings, the solver."""

import copy
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp

from .. import spatial
from .._geometry import AbstractWorkspace, rectangle, spatial_workspace, workspace
from .._needle.planar import Controls, Needle
from .._planning import PlannerConfig, PlanningProblem
from .._rollout import AbstractSolver, Adaptive, FixedStep
from .._tissue import TissueMap
from .._uncertainty import NOISE_SOURCES, Noise
from . import _labels, _registered
from ._maps import map_parameters, resolve_map, static_parameters
from ._schema import _SCHEMA, _SEGMENT_3D, _SPATIAL, ScenarioError, _is_number, _max_steps


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: `data` holds every section present, defaults filled in."""

    data: dict[str, Any]
    """Every section present, by name, defaults filled in."""
    source: str
    """Where it came from (the file path), for messages."""

    def fail(self, key: str, expected: str) -> ScenarioError:
        """The error to raise about `key`.

        Args:
            key: the dotted key (or `[section]`).
            expected: what was expected, in words.

        Returns:
            A `ScenarioError` naming the file and the key.
        """
        return ScenarioError(f"{self.source}: {key}: {expected}")

    @property
    def dimension(self) -> int:
        """3 when `[entry]` has `z` (a 3D scenario, `docs/model3d.md`), else 2."""
        return 3 if "z" in self.data.get("entry", {}) else 2

    def require(self, *sections: str) -> None:
        """Raise unless every named section is present (what a command needs)."""
        for section in sections:
            if section not in self.data:
                raise self.fail(f"[{section}]", f"this command needs the [{section}] section")

    def require_planning(self) -> None:
        """Raise unless the scenario has every section a plan needs."""
        self.require("needle", "tissue", "entry", "workspace", "target")

    # --- the differentiable scalars -------------------------------------------------

    def parameters(self) -> dict[str, float]:
        """Every scalar a rollout depends on smoothly, by dotted path: entry.x/y/angle/time,
        needle.curvature/speed, numeric tissue parameters, insertion.segments.N.duration and
        .duty (3D also .roll and .spin).
        These are what `--grad` and `--sweep` may name."""
        values: dict[str, float] = {}
        for section in ("entry", "needle"):
            for key, value in self.data.get(section, {}).items():
                if isinstance(value, list):  # a 3D entry's direction and bevel, item by item
                    values.update({f"{section}.{key}.{i}": float(v) for i, v in enumerate(value)})
                elif (section, key) != ("needle", "rotation_time"):  # the planner's, not a rollout's
                    values[f"{section}.{key}"] = float(value)
        tissue = self.data.get("tissue", {})
        factory = resolve_map(tissue["map"], near=Path(self.source).parent) if tissue else None
        static = static_parameters(factory) if tissue else set()
        for key in getattr(factory, "smooth_parameters", ()):  # a factory's values, given or not
            values[f"tissue.{key}"] = float(tissue.get(key, map_parameters(factory)[key]))
        for key, value in tissue.items():
            if key != "map" and key not in static and _is_number(value):
                values[f"tissue.{key}"] = float(value)
        keys = _SEGMENT_3D if self.dimension == 3 else ("duration", "duty")
        for index, segment in enumerate(self.data.get("insertion", {}).get("segments", [])):
            values.update({f"insertion.segments.{index}.{key}": float(segment.get(key, 0.0)) for key in keys})
        return values

    def planning_parameters(self) -> dict[str, float]:
        """Every scalar a plan depends on, by dotted path: what `plan --sweep` may name.
        entry.x/y/angle/time, needle.curvature/speed/rotation_time, numeric tissue
        parameters, and planner.seed/goal_bias/clearance/segment_times.N (N indexes the
        segment times, also when the file gives one `segment_time`)."""
        self.require("needle", "tissue", "entry")
        values = {key: value for key, value in self.parameters().items() if not key.startswith("insertion.")}
        values["needle.rotation_time"] = float(self.data["needle"]["rotation_time"])
        settings = self.planner_settings()
        for key in ("seed", "goal_bias", "clearance"):
            values[f"planner.{key}"] = float(settings[key])
        values.update({f"planner.segment_times.{i}": float(d) for i, d in enumerate(settings["segment_times"])})
        return values

    def check_parameter(self, key: str, *, planning: bool = False) -> None:
        """Raise unless `key` names one of `parameters()` (`planning_parameters()` when
        `planning`).

        Args:
            key: a dotted key such as `"entry.angle"`.
            planning: check against the planner's scalars.
        """
        known = self.planning_parameters() if planning else self.parameters()
        if key not in known:
            what = "planning scenario scalar" if planning else "differentiable scenario scalar"
            raise self.fail(key, f"not a {what} (one of: {', '.join(known)})")

    def tissue_map(self, values: Mapping[str, Any] | None = None) -> TissueMap:
        """The tissue map.

        Args:
            values: numeric parameters by dotted path (`"tissue.amplitude"`), replacing the
                file's; they may be traced, so gradients reach them.

        Returns:
            The map: the `[tissue]` class or factory called with its parameters.
        """
        values = values or {}
        table = dict(self.data["tissue"])
        if table["map"] == _registered.NAME:
            psi = _registered.build(table, self.source, self.data.get("workspace", {}).get("bounds"))
            if "tissue.scale" in values:
                psi = eqx.tree_at(lambda m: m.scale, psi, jnp.asarray(values["tissue.scale"], dtype=float))
            return psi
        factory = resolve_map(table.pop("map"), near=Path(self.source).parent)
        kwargs = {key: values.get(f"tissue.{key}", value) for key, value in table.items()}
        return factory(**kwargs)

    def needle(self, values: Mapping[str, Any] | None = None) -> Needle | spatial.Needle:
        """The `[needle]` section's `Needle` (`spatial.Needle` in a 3D scenario).

        Args:
            values: `needle.curvature` and `needle.speed` by dotted path, replacing the file's
                (traced or not).

        Returns:
            The `Needle` or `spatial.Needle`.
        """
        self.require("needle")
        table, values = self.data["needle"], values or {}
        return (spatial.Needle if self.dimension == 3 else Needle)(
            curvature=values.get("needle.curvature", table["curvature"]),
            speed=values.get("needle.speed", table["speed"]),
            rotation_time=values.get("needle.rotation_time", table["rotation_time"]),
        )

    def problem(
        self, values: Mapping[str, Any] | None = None, *, varying: Iterable[str] = ()
    ) -> tuple[TissueMap, Needle | spatial.Needle, Controls | spatial.Controls, Any, Any]:
        """The arguments of the rollout functions.

        Args:
            values: any scalar of `parameters()` by dotted path, replacing the file's
                (traced or not).
            varying: the keys that sweeps or gradients vary. A 3D segment pauses for its roll
                (with `needle.rotation_time > 0`) when the file's roll is not 0 or its roll
                varies.

        Returns:
            `(psi, needle, controls, entry, t0)`.
        """
        self.require("needle", "tissue", "entry", "insertion")
        merged = {**self.parameters(), **(values or {})}
        needle = self.needle(merged)
        if self.dimension == 3:
            return self._spatial_problem(needle, merged, values, set(varying))
        entry = self._entry(merged)
        segments = self.data["insertion"]["segments"]
        column = self._segment_column(merged)
        ctrl = Controls(jnp.asarray([float(s["bevel"]) for s in segments]), column("duration"), column("duty"))
        return self.tissue_map(values), needle, ctrl, entry, merged["entry.time"]

    def _entry(self, merged: Mapping[str, Any]) -> Any:
        """The canonical entry state of `[entry]`, its scalars taken from `merged`: `(x, y,
        angle)` in the plane, `spatial.entry_state` of the position, direction and bevel in 3D."""
        if self.dimension == 2:
            return jnp.stack([jnp.asarray(merged[f"entry.{k}"], dtype=float) for k in ("x", "y", "angle")])

        def vector(key):
            return jnp.stack([jnp.asarray(merged[f"{key}.{i}"], dtype=float) for i in range(3)])

        position = jnp.stack([jnp.asarray(merged[f"entry.{k}"], dtype=float) for k in "xyz"])
        return spatial.entry_state(position, vector("entry.direction"), vector("entry.bevel"))

    def _segment_column(self, merged: Mapping[str, Any]) -> Any:
        """`column(key)`: the `[insertion]` segments' `key` (duration, duty, roll, spin) as one
        array, each value taken from `merged` (traced or not)."""
        count = len(self.data["insertion"]["segments"])

        def column(key):
            return jnp.stack([jnp.asarray(merged[f"insertion.segments.{i}.{key}"], dtype=float) for i in range(count)])

        return column

    def _spatial_problem(self, needle, merged, values, varying):
        entry = self._entry(merged)
        segs = self.data["insertion"]["segments"]
        column = self._segment_column(merged)
        duration = column("duration")
        ctrl = spatial.Controls(column("roll"), column("spin"), duration, jnp.ones_like(duration), column("duty"))
        if self.data["needle"]["rotation_time"] > 0:
            # A pause where a segment rolls, or may (its roll is given as a value: swept, traced).
            rolls = [s["roll"] != 0 or f"insertion.segments.{i}.roll" in varying for i, s in enumerate(segs)]
            ctrl = needle.with_pauses(ctrl, where=rolls)
        return self.tissue_map(values), needle, ctrl, entry, merged["entry.time"]

    def target_outline(self) -> list[list[float]]:
        """The `[target]` as a polygon outline (a rectangle's four corners, or the polygon)."""
        self.require("target")
        target = self.data["target"]
        return target["polygon"] if "polygon" in target else rectangle(target["center"], target["half_size"])

    def workspace(self) -> AbstractWorkspace:
        """The `[workspace]` and `[target]` sections as a `Workspace` (a `SpatialWorkspace`
        of spheres, capsules and a target ball in a 3D scenario; a `LabelWorkspace` of a
        label image in either)."""
        self.require("workspace", "target")
        table = self.data["workspace"]
        if _labels.labelled(self.data):
            return _labels.build(self.data, self.source)
        if self.dimension == 3:
            return spatial_workspace(table["bounds"], table["spheres"], table["capsules"], self.data["target"])
        return workspace(table["bounds"], table["obstacles"], self.target_outline())

    def planning_problem(self, values: Mapping[str, Any] | None = None) -> PlanningProblem:
        """The `PlanningProblem` of `[needle]`, `[tissue]`, `[entry]`, `[workspace]`,
        `[target]` and `[planner]`.

        Args:
            values: any scalar of `planning_parameters()` by dotted path, replacing the
                file's (traced or not; `planner.seed` an integer).

        Returns:
            The problem.
        """
        self.require_planning()
        merged = {**self.planning_parameters(), **(values or {})}
        times = len(self.planner_settings()["segment_times"])
        return PlanningProblem(
            tissue=self.tissue_map(values),
            needle=self.needle(merged),
            entry=self._entry(merged),
            workspace=self.workspace(),
            entry_time=jnp.asarray(merged["entry.time"], dtype=float),
            segment_times=jnp.stack([jnp.asarray(merged[f"planner.segment_times.{i}"], float) for i in range(times)]),
            goal_bias=jnp.asarray(merged["planner.goal_bias"], dtype=float),
            clearance=jnp.asarray(merged["planner.clearance"], dtype=float),
            # the file's seed as the integer it is; a swept seed comes as an integer array
            key=values["planner.seed"] if "planner.seed" in (values or {}) else self.planner_settings()["seed"],
        )

    def planner_settings(self) -> dict[str, Any]:
        """Every `[planner]` key, defaults filled in; `segment_times` is always the list (from
        `segment_time` when only that is given, default `[4.0]`)."""
        settings = {key: default for key, (_, default) in _SCHEMA["planner"].items()} | self.data.get("planner", {})
        if settings["segment_times"] is None:
            settings["segment_times"] = [settings["segment_time"] if settings["segment_time"] is not None else 4.0]
        return settings

    def planner_config(self) -> PlannerConfig:
        """The `[planner]` section's static settings (the others are traced arguments)."""
        settings = self.planner_settings()
        return PlannerConfig(
            iterations=settings["iterations"], batch=settings["batch"], stop=settings["stop"],
            goal=settings["goal"], steps=settings["steps"], max_steps=_max_steps(settings), capacity=settings["capacity"],
            rolls=settings["rolls"], duties=tuple(settings["duties"]),
        )  # fmt: skip

    def optimize_settings(self) -> dict[str, Any]:
        """Every `[optimize]` key, defaults filled in (the section may be absent). A 3D
        scenario's `free` defaults to `["entry.direction"]`, a planar one's to
        `["entry.angle"]`."""
        return self._filled("optimize", (_SPATIAL if self.dimension == 3 else _SCHEMA)["optimize"])

    def uncertainty_settings(self) -> dict[str, Any]:
        """Every `[uncertainty]` key, defaults filled in (the section may be absent: no noise)."""
        return self._filled("uncertainty", _SCHEMA["uncertainty"])

    def _filled(self, section: str, schema: Mapping[str, tuple[str, Any]]) -> dict[str, Any]:
        """The section's keys over copies of `schema`'s defaults (the section may be absent)."""
        defaults = {key: copy.deepcopy(default) for key, (_, default) in schema.items()}
        return defaults | self.data.get(section, {})

    def noise(self) -> Noise:
        """The `[uncertainty]` section's standard deviations as a `Noise` (`docs/uncertainty.md`).

        Returns:
            The noise model; all zero without the section.
        """
        settings = self.uncertainty_settings()
        deviations = {f"{source}_sd": float(settings[f"{source}_sd"]) for source in NOISE_SOURCES}
        return Noise(**deviations, tissue_sd={k: float(v) for k, v in settings["tissue_sd"].items()})

    def target_center(self) -> list[float]:
        """The `[target]`'s centre, cm: `center` (a 3D ball's too), or a polygon's centroid."""
        self.require("target")
        target = self.data["target"]
        if "label" in target:  # its deepest voxel
            return [float(c) for c in self.workspace().target_center()]
        if "polygon" not in target:
            return [float(c) for c in target["center"]]
        import shapely

        centroid = shapely.Polygon(target["polygon"]).centroid
        return [centroid.x, centroid.y]

    def solver(self, *, batch: bool = False) -> AbstractSolver:
        """The rollout method: `[solver] method`, else adaptive for one trajectory and the
        fast fixed-step path for batches.

        Args:
            batch: whether the rollout is a batch (a sweep).

        Returns:
            `Adaptive` or `FixedStep`, with the section's settings.
        """
        table = self.data.get("solver", {})
        method = table.get("method") or ("fixed" if batch else "adaptive")
        defaults = {key: default for key, (_, default) in _SCHEMA["solver"].items()}
        table = {**defaults, **table}
        if method == "fixed":
            return FixedStep(steps=table["steps"])
        return Adaptive(rtol=table["rtol"], atol=table["atol"], saves=table["saves"], max_steps=table["max_steps"])


# --- loading -----------------------------------------------------------------------
