"""Scenario files (TOML): loading, `--set` overrides, validation, and building the problem.

Everything a user can get wrong is caught here, before any rollout or plan runs, as a
`ScenarioError` whose one-line message names the file, the key and what was expected.
The format is the README's "Scenario files"; `[solver]` is needlejax's extension. Polygon
validity (simple, at least 3 vertices, no self-intersection) is shapely's.
"""

import copy
import inspect
import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from .geometry import Workspace, rectangle, workspace
from .kinematics import Needle
from .needle3d import Controls3, Needle3, entry_state
from .planning import PlannerConfig, PlanningProblem, longest_child_steps
from .rollout import Adaptive, Controls, FixedStep, Solver
from .tissue import TissueMap, map_parameters, resolve_map, static_parameters


class ScenarioError(ValueError):
    """A scenario that cannot be used; `str(error)` is the one-line message for the user."""


_NUMBER = "a finite number"
_REQUIRED = object()

# section -> key -> (expected kind, default); _REQUIRED marks keys without a default.
_SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {
    "needle": {"curvature": (_NUMBER, _REQUIRED), "speed": (_NUMBER, _REQUIRED), "rotation_time": (_NUMBER, 0.0)},
    "entry": {
        "x": (_NUMBER, _REQUIRED),
        "y": (_NUMBER, _REQUIRED),
        "angle": (_NUMBER, _REQUIRED),
        "time": (_NUMBER, 0.0),
    },
    "insertion": {"segments": ("a list of {bevel, duration} tables", _REQUIRED)},
    "workspace": {"bounds": ("[xmin, ymin, xmax, ymax]", _REQUIRED), "obstacles": ("a list of polygons", [])},
    "target": {
        "center": ("[x, y]", None),
        "half_size": ("[hx, hy]", None),
        "polygon": ("a polygon [[x, y], ...]", None),
    },
    "planner": {
        "segment_time": (_NUMBER, None),
        "segment_times": ("a non-empty list of positive times (s)", None),
        "goal": ('"along" or "end"', "along"),
        "iterations": ("an integer", 400),
        "batch": ("an integer", 1),
        "goal_bias": (_NUMBER, 0.1),
        "clearance": (_NUMBER, 0.05),
        "stop": ('"budget" or "first_solution"', "budget"),
        "seed": ("an integer", 0),
        "steps": ("an integer", 4),
        "capacity": ("an integer", None),
    },
    "solver": {
        "method": ('"adaptive" or "fixed"', None),
        "rtol": (_NUMBER, 1e-10),
        "atol": (_NUMBER, 1e-10),
        "saves": ("an integer", 200),
        "max_steps": ("an integer", 65536),
        "steps": ("an integer", 64),
    },
    "optimize": {
        "mode": ('"plan" or "aim"', "plan"),
        "free": ("a non-empty list of free values", ["entry.angle"]),
        "angle_range": ("[lo, hi] (rad)", [-math.pi / 2, math.pi / 2]),
        "time_range": ("[lo, hi] (s)", [0.0, 48.0]),
        "entry_edge": ("[[x0, y0], [x1, y1]]", None),
        "starts": ("an integer", 64),
        "steps": ("an integer", 200),
        "optimizer": ('"adam" or "lbfgs"', "adam"),
        "learning_rate": (_NUMBER, 0.01),
        "seed": ("an integer", 0),
    },
}
_SECTIONS = ("needle", "tissue", "entry", "insertion", "workspace", "target", "planner", "solver", "optimize")

# A scenario is 3D when [entry] has z (docs/model3d.md): its entry and segments differ.
_ENTRY_3D: dict[str, tuple[str, Any]] = {
    "x": (_NUMBER, _REQUIRED),
    "y": (_NUMBER, _REQUIRED),
    "z": (_NUMBER, _REQUIRED),
    "direction": ("[dx, dy, dz] (the canonical tangent)", _REQUIRED),
    "bevel": ("[bx, by, bz] (the side the needle curves towards)", _REQUIRED),
    "time": (_NUMBER, 0.0),
}
_SEGMENT_2D = ("bevel", "duration")
_SEGMENT_3D = ("duration", "roll", "spin")
_PLANAR_ONLY = ("workspace", "target", "planner", "optimize")


def _did_you_mean(name: str, known) -> str:
    """`"; did you mean 'x'?"` for the closest known name, or nothing."""
    import difflib

    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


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
        if self.dimension == 3 and set(sections) & set(_PLANAR_ONLY):
            raise self.fail(
                "entry.z", "a planar scenario for this command: 3D scenarios simulate (plan and optimize are planar)"
            )
        for section in sections:
            if section not in self.data:
                raise self.fail(f"[{section}]", f"this command needs the [{section}] section")

    # --- the differentiable scalars -------------------------------------------------

    def parameters(self) -> dict[str, float]:
        """Every scalar a rollout depends on smoothly, by dotted path: entry.x/y/angle/time,
        needle.curvature/speed, numeric tissue parameters, insertion.segments.N.duration.
        These are what `--grad` and `--sweep` may name."""
        values: dict[str, float] = {}
        for section in ("entry", "needle"):
            for key, value in self.data.get(section, {}).items():
                if isinstance(value, list):  # a 3D entry's direction and bevel, item by item
                    values.update({f"{section}.{key}.{i}": float(v) for i, v in enumerate(value)})
                elif (section, key) != ("needle", "rotation_time"):  # the planner's, not a rollout's
                    values[f"{section}.{key}"] = float(value)
        tissue = self.data.get("tissue", {})
        static = static_parameters(resolve_map(tissue["map"], near=Path(self.source).parent)) if tissue else set()
        for key, value in tissue.items():
            if key != "map" and key not in static and _is_number(value):
                values[f"tissue.{key}"] = float(value)
        keys = _SEGMENT_3D if self.dimension == 3 else ("duration",)
        for index, segment in enumerate(self.data.get("insertion", {}).get("segments", [])):
            values.update({f"insertion.segments.{index}.{key}": float(segment[key]) for key in keys})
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
        factory = resolve_map(table.pop("map"), near=Path(self.source).parent)
        kwargs = {key: values.get(f"tissue.{key}", value) for key, value in table.items()}
        return factory(**kwargs)

    def needle(self, values: Mapping[str, Any] | None = None) -> Needle | Needle3:
        """The `[needle]` section's `Needle` (`Needle3` in a 3D scenario).

        Args:
            values: `needle.curvature` and `needle.speed` by dotted path, replacing the file's
                (traced or not).

        Returns:
            The `Needle` or `Needle3`.
        """
        self.require("needle")
        table, values = self.data["needle"], values or {}
        return (Needle3 if self.dimension == 3 else Needle)(
            curvature=values.get("needle.curvature", table["curvature"]),
            speed=values.get("needle.speed", table["speed"]),
            rotation_time=values.get("needle.rotation_time", table["rotation_time"]),
        )

    def problem(
        self, values: Mapping[str, Any] | None = None, *, varying: Iterable[str] = ()
    ) -> tuple[TissueMap, Needle | Needle3, Controls | Controls3, Any, Any]:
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
            return self._problem3(needle, merged, values, set(varying))
        entry = jnp.stack([jnp.asarray(merged[f"entry.{k}"], dtype=float) for k in ("x", "y", "angle")])
        segments = self.data["insertion"]["segments"]
        ctrl = Controls(
            bevel=jnp.asarray([float(s["bevel"]) for s in segments]),
            duration=jnp.stack(
                [jnp.asarray(merged[f"insertion.segments.{i}.duration"], dtype=float) for i in range(len(segments))]
            ),
        )
        return self.tissue_map(values), needle, ctrl, entry, merged["entry.time"]

    def _problem3(self, needle, merged, values, varying):
        def vector(key):
            return jnp.stack([jnp.asarray(merged[f"{key}.{i}"], dtype=float) for i in range(3)])

        position = jnp.stack([jnp.asarray(merged[f"entry.{k}"], dtype=float) for k in "xyz"])
        entry = entry_state(position, vector("entry.direction"), vector("entry.bevel"))
        segs = self.data["insertion"]["segments"]
        count = len(segs)

        def column(key):
            return jnp.stack([jnp.asarray(merged[f"insertion.segments.{i}.{key}"], dtype=float) for i in range(count)])

        duration = column("duration")
        ctrl = Controls3(column("roll"), column("spin"), duration, jnp.ones_like(duration))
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

    def workspace(self) -> Workspace:
        """The `[workspace]` and `[target]` sections as a planner's `Workspace`."""
        self.require("workspace", "target")
        return workspace(self.data["workspace"]["bounds"], self.data["workspace"]["obstacles"], self.target_outline())

    def planning_problem(self, values: Mapping[str, Any] | None = None) -> PlanningProblem:
        """The `PlanningProblem` of `[needle]`, `[tissue]`, `[entry]`, `[workspace]`,
        `[target]` and `[planner]`.

        Args:
            values: any scalar of `planning_parameters()` by dotted path, replacing the
                file's (traced or not; `planner.seed` an integer).

        Returns:
            The problem.
        """
        self.require("needle", "tissue", "entry", "workspace", "target")
        merged = {**self.planning_parameters(), **(values or {})}
        times = len(self.planner_settings()["segment_times"])
        return PlanningProblem(
            tissue=self.tissue_map(values),
            needle=self.needle(merged),
            entry=jnp.stack([jnp.asarray(merged[f"entry.{k}"], dtype=float) for k in ("x", "y", "angle")]),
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
        )  # fmt: skip

    def optimize_settings(self) -> dict[str, Any]:
        """Every `[optimize]` key, defaults filled in (the section may be absent)."""
        defaults = {key: copy.deepcopy(default) for key, (_, default) in _SCHEMA["optimize"].items()}
        return defaults | self.data.get("optimize", {})

    def target_center(self) -> list[float]:
        """The `[target]`'s centre, cm: `center`, or a polygon's centroid."""
        self.require("target")
        target = self.data["target"]
        if "polygon" not in target:
            return [float(c) for c in target["center"]]
        import shapely

        centroid = shapely.Polygon(target["polygon"]).centroid
        return [centroid.x, centroid.y]

    def solver(self, *, batch: bool = False) -> Solver:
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


def load(path: str | Path, overrides: Iterable[str] = ()) -> Scenario:
    """Read, override and validate a scenario file.

    Args:
        path: the TOML file.
        overrides: `KEY=VALUE` strings, as `--set` takes them.

    Returns:
        The validated `Scenario`.

    Raises:
        ScenarioError: on the first problem, naming the file and the key.
    """
    source = str(path)
    try:
        with open(path, "rb") as file:
            raw = tomllib.load(file)
    except FileNotFoundError:
        raise ScenarioError(f"{source}: no such file") from None
    except IsADirectoryError:
        raise ScenarioError(f"{source}: a folder, not a scenario file") from None
    except PermissionError:
        raise ScenarioError(f"{source}: cannot be read (permission denied)") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{source}: not UTF-8 text (TOML files are UTF-8)") from None
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{source}: not valid TOML: {error}") from None
    for override in overrides:
        apply_override(raw, override, source)
    return validate(raw, source)


def parse_value(text: str) -> Any:
    """A `--set` value.

    Args:
        text: TOML syntax (`3`, `0.9`, `"a"`, `[1, 2]`, `true`), or bare text.

    Returns:
        The parsed value, else the text itself.
    """
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(raw: dict, override: str, source: str = "--set") -> None:
    """Set `a.b.0.c=VALUE` in the raw table: tables by key, lists by index.

    Args:
        raw: the file's tables, changed in place.
        override: `KEY=VALUE`.
        source: the file, for messages.

    Raises:
        ScenarioError: for a malformed override or a key that does not exist.
    """
    key, sep, text = override.partition("=")
    if not sep or not key:
        raise ScenarioError(f"--set {override}: expected KEY=VALUE")
    parts = key.split(".")
    node: Any = raw
    for depth, part in enumerate(parts[:-1]):
        node = _child(node, part, ".".join(parts[: depth + 1]), source, create=depth == 0)
    last = parts[-1]
    if isinstance(node, list):
        _child(node, last, key, source, create=False)
        node[int(last)] = parse_value(text)
    elif isinstance(node, dict):
        node[last] = parse_value(text)
    else:
        raise ScenarioError(f"{source}: {key}: cannot set inside a {type(node).__name__}")


def _child(node, part, key, source, create):
    if isinstance(node, dict):
        if part not in node:
            if not create:
                raise ScenarioError(f"{source}: {key}: no such key to set")
            node[part] = {}
        return node[part]
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise ScenarioError(f"{source}: {key}: expected a list index below {len(node)}")
        return node[int(part)]
    raise ScenarioError(f"{source}: {key}: cannot set inside a {type(node).__name__}")


def validate(raw: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Check every section present and fill defaults.

    Args:
        raw: the file's tables.
        source: the file, for messages.

    Returns:
        The validated `Scenario`.

    Raises:
        ScenarioError: on the first problem.
    """

    def fail(key, expected, value=_REQUIRED):
        got = "" if value is _REQUIRED else f", got {value!r}"
        return ScenarioError(f"{source}: {key}: expected {expected}{got}")

    data: dict[str, Any] = {}
    for section, table in raw.items():
        if section not in _SECTIONS:
            raise fail(section, f"a known section ({', '.join(_SECTIONS)}){_did_you_mean(section, _SECTIONS)}")
        if not isinstance(table, dict):
            raise fail(section, "a table", table)
        data[section] = copy.deepcopy(table)

    three = isinstance(data.get("entry"), dict) and "z" in data["entry"]
    if not three and isinstance(data.get("entry"), dict) and {"direction", "bevel"} & set(data["entry"]):
        raise fail("entry.z", "a value (this key is required: direction and bevel make a 3D entry)")
    if three:
        for section in _PLANAR_ONLY:
            if section in data:
                raise fail(f"[{section}]", "no such section in a 3D scenario (entry.z given): 3D scenarios simulate; "
                           "planning and optimising are planar")  # fmt: skip
    schemas = {**_SCHEMA, "entry": _ENTRY_3D} if three else _SCHEMA
    for section, schema in schemas.items():
        if section not in data:
            continue
        table = data[section]
        for key in table:
            if key not in schema:
                known = f"a known key of [{section}] ({', '.join(schema)})"
                raise fail(f"{section}.{key}", known + _did_you_mean(key, schema))
        for key, (_, default) in schema.items():
            if key not in table:
                if default is _REQUIRED:
                    raise fail(f"{section}.{key}", "a value (this key is required)")
                if default is not None:
                    table[key] = copy.deepcopy(default)
        for key, (kind, _) in schema.items():
            if kind == _NUMBER and key in table and not _is_number(table[key]):
                raise fail(f"{section}.{key}", kind, table[key])

    if "needle" in data and data["needle"]["speed"] <= 0:
        raise fail("needle.speed", "a positive speed (cm/s)", data["needle"]["speed"])
    if "needle" in data and data["needle"]["rotation_time"] < 0:
        raise fail("needle.rotation_time", "a non-negative time (s)", data["needle"]["rotation_time"])
    if three:
        _validate_entry3(data["entry"], fail)
    if "tissue" in data:
        _validate_tissue(data["tissue"], fail, source, 3 if three else 2)
    if "insertion" in data:
        _validate_segments(data["insertion"]["segments"], fail, three)
    if "solver" in data:
        _validate_solver(data["solver"], fail)
    if "planner" in data:
        _validate_planner(data["planner"], fail)
    if "workspace" in data:
        _validate_workspace(data, fail)
    if "optimize" in data:
        _validate_optimize(data["optimize"], fail)
    return Scenario(data=data, source=source)


def _validate_entry3(entry, fail):
    vectors = {}
    for key in ("direction", "bevel"):
        value = entry[key]
        if not (isinstance(value, list) and len(value) == 3 and all(_is_number(v) for v in value)):
            raise fail(f"entry.{key}", "[x, y, z] finite numbers", value)
        if math.hypot(*value) == 0:
            raise fail(f"entry.{key}", "a vector of non-zero length", value)
        vectors[key] = [float(v) for v in value]
    (dx, dy, dz), (bx, by, bz) = vectors["direction"], vectors["bevel"]
    cross = math.hypot(dy * bz - dz * by, dz * bx - dx * bz, dx * by - dy * bx)
    if cross <= 1e-9 * math.hypot(dx, dy, dz) * math.hypot(bx, by, bz):
        raise fail("entry.bevel", "a vector not parallel to entry.direction (its perpendicular part is the side "
                   "the needle curves towards)", entry["bevel"])  # fmt: skip


def _validate_tissue(table, fail, source, dimension):
    if "map" not in table:
        raise fail("tissue.map", "a value (this key is required)")
    if not isinstance(table["map"], str):
        raise fail("tissue.map", "a map name or 'module:factory'", table["map"])
    try:
        factory = resolve_map(table["map"], near=Path(source).parent)
    except ValueError as error:
        if str(error).startswith("unknown map"):
            raise fail("tissue.map", str(error).replace("unknown map", "a known map, not")) from None
        raise ScenarioError(f"{source}: tissue.map: {error}") from None
    try:
        accepted = map_parameters(factory)
    except (TypeError, ValueError):
        raise fail("tissue.map", f"a Module class or a factory of maps, not {table['map']!r}") from None
    takes_any = any(p.kind == p.VAR_KEYWORD for p in inspect.signature(factory).parameters.values())
    given = [key for key in table if key != "map"]
    if given and not takes_any and not accepted:
        # It takes no parameters by name at all: the map, not the parameters, is the mistake.
        raise fail("tissue.map", f"a map class or factory taking {', '.join(given)} ({table['map']!r} takes none)")
    for key, value in table.items():
        if key == "map":
            continue
        if key not in accepted and not takes_any:
            raise fail(f"tissue.{key}", f"a parameter of map {table['map']!r} ({', '.join(accepted) or 'none'})")
        if not _is_number(value):
            raise fail(f"tissue.{key}", "a finite number", value)
    missing = [k for k, d in accepted.items() if d is inspect.Parameter.empty and k not in table]
    if missing:
        raise fail(f"tissue.{missing[0]}", f"a value (map {table['map']!r} requires it)")
    _check_map(factory, {k: v for k, v in table.items() if k != "map"}, table["map"], fail, dimension)


def _check_map(factory, parameters, name, fail, dimension):
    """Build the map and trace one call (no computation): a callable that is not a map
    factory fails here, with the key, rather than inside JAX."""
    import jax

    try:
        psi = factory(**parameters)
        shape = jax.eval_shape(psi, jax.ShapeDtypeStruct((dimension,), float), 0.0).shape
    except Exception as error:  # whatever a user's factory raises
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        kind = f"a {dimension}D map psi(p, t)" + (" (entry.z makes the scenario 3D)" if dimension == 3 else "")
        raise fail("tissue.map", f"{kind} ({name!r} fails on a point of shape ({dimension},): {message})") from None
    if shape != (dimension,):
        raise fail("tissue.map", f"a map psi(p, t) returning a point of shape ({dimension},), not {shape}")


def _validate_segments(segments, fail, three=False):
    keys, shape = (_SEGMENT_3D, "{duration, roll, spin}") if three else (_SEGMENT_2D, "{bevel, duration}")
    if not isinstance(segments, list) or not segments:
        raise fail("insertion.segments", f"a non-empty list of {shape} tables", segments)
    for index, segment in enumerate(segments):
        key = f"insertion.segments.{index}"
        if not isinstance(segment, dict):
            raise fail(key, f"a table {shape}", segment)
        for name in segment:
            if name in keys:
                continue
            if three and name == "bevel":
                raise fail(f"{key}.bevel", "no bevel = ±1 in a 3D segment: turn the bevel with roll (rad), spin "
                           "(rad/s)")  # fmt: skip
            if not three and name in _SEGMENT_3D:
                raise fail(f"{key}.{name}", "a key of a planar segment (bevel, duration); roll and spin belong to "
                           "3D scenarios, whose entry has z")  # fmt: skip
            raise fail(f"{key}.{name}", f"a known key of a segment ({', '.join(keys)})" + _did_you_mean(name, keys))
        if three:
            for name in ("roll", "spin"):
                segment.setdefault(name, 0.0)
                if not _is_number(segment[name]):
                    raise fail(f"{key}.{name}", "a finite number" + (" (rad)" if name == "roll" else " (rad/s)"),
                               segment[name])  # fmt: skip
        elif "bevel" not in segment or segment["bevel"] not in (1, -1, 0) or isinstance(segment["bevel"], bool):
            raise fail(f"{key}.bevel", "1, -1, or 0 (a pause)", segment.get("bevel"))
        duration = segment.get("duration")
        if not _is_number(duration):
            raise fail(f"{key}.duration", "a number of seconds", duration)
        if duration <= 0:
            raise fail(f"{key}.duration", "a positive duration (s)", duration)


def _validate_solver(table, fail):
    if "method" in table and table["method"] not in ("adaptive", "fixed"):
        raise fail("solver.method", '"adaptive" or "fixed"', table["method"])
    for key in ("saves", "max_steps", "steps"):
        if not _is_integer(table[key]) or table[key] < 1:
            raise fail(f"solver.{key}", "a positive integer", table[key])
    for key in ("rtol", "atol"):
        if table[key] <= 0:
            raise fail(f"solver.{key}", "a positive tolerance", table[key])


def _max_steps(settings) -> int | None:
    """`PlannerConfig.max_steps` for several segment times: `ceil(steps·max/min)`."""
    times = settings["segment_times"]
    if len(times) < 2:
        return None
    return longest_child_steps(settings["steps"], min(times), max(times))


def _validate_planner(table, fail):
    for key in ("iterations", "batch"):
        if not _is_integer(table[key]) or table[key] < 1:
            raise fail(f"planner.{key}", "a positive integer", table[key])
    if not _is_integer(table["steps"]) or table["steps"] < 1:
        raise fail("planner.steps", "a positive integer", table["steps"])
    if "capacity" in table and (not _is_integer(table["capacity"]) or table["capacity"] < 1):
        raise fail("planner.capacity", "a positive integer", table["capacity"])
    if not _is_integer(table["seed"]) or not 0 <= table["seed"] < 2**31:
        raise fail("planner.seed", "an integer in [0, 2^31)", table["seed"])
    if "segment_time" in table and "segment_times" in table:
        raise fail("planner.segment_times", "either segment_time or segment_times, not both")
    if "segment_time" in table and table["segment_time"] <= 0:
        raise fail("planner.segment_time", "a positive time (s)", table["segment_time"])
    if "segment_times" in table:
        times = table["segment_times"]
        if not (isinstance(times, list) and times and all(_is_number(d) and d > 0 for d in times)):
            raise fail("planner.segment_times", "a non-empty list of positive times (s)", times)
    if table["goal"] not in ("along", "end"):
        raise fail("planner.goal", '"along" or "end"', table["goal"])
    if not 0 <= table["goal_bias"] <= 1:
        raise fail("planner.goal_bias", "a probability in [0, 1]", table["goal_bias"])
    if table["clearance"] < 0:
        raise fail("planner.clearance", "a non-negative distance (cm)", table["clearance"])
    if table["stop"] not in ("budget", "first_solution"):
        raise fail("planner.stop", '"budget" or "first_solution"', table["stop"])


def _validate_optimize(table, fail):
    from .optimize import FREE_VALUES

    if table["mode"] not in ("plan", "aim"):
        raise fail("optimize.mode", '"plan" or "aim"', table["mode"])
    free = table["free"]
    if not isinstance(free, list) or not free:
        raise fail("optimize.free", f"a non-empty list of {', '.join(FREE_VALUES)}", free)
    for index, name in enumerate(free):
        if name not in FREE_VALUES:
            raise fail(f"optimize.free.{index}", f"one of {', '.join(FREE_VALUES)}", name)
    if len(set(free)) < len(free):
        raise fail("optimize.free", "each free value once", free)
    for key in ("angle_range", "time_range"):
        value = table[key]
        if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
            raise fail(f"optimize.{key}", "[lo, hi] numbers", value)
        if value[0] >= value[1]:
            raise fail(f"optimize.{key}", "lo < hi", value)
    if "entry_edge" in table:
        edge = _points(table["entry_edge"], "optimize.entry_edge", fail, "[[x0, y0], [x1, y1]]")
        if len(edge) != 2 or edge[0] == edge[1]:
            raise fail("optimize.entry_edge", "two distinct points [[x0, y0], [x1, y1]]", table["entry_edge"])
    elif "entry.along" in free:
        raise fail("optimize.entry_edge", "a segment [[x0, y0], [x1, y1]] (entry.along is free)")
    for key in ("starts", "steps"):
        if not _is_integer(table[key]) or table[key] < 1:
            raise fail(f"optimize.{key}", "a positive integer", table[key])
    if table["optimizer"] not in ("adam", "lbfgs"):
        raise fail("optimize.optimizer", '"adam" or "lbfgs"', table["optimizer"])
    if table["learning_rate"] <= 0:
        raise fail("optimize.learning_rate", "a positive learning rate", table["learning_rate"])
    if not _is_integer(table["seed"]) or not 0 <= table["seed"] < 2**31:
        raise fail("optimize.seed", "an integer in [0, 2^31)", table["seed"])


def _points(value, key, fail, expected):
    if not isinstance(value, list) or not all(
        isinstance(v, list) and len(v) == 2 and all(_is_number(c) for c in v) for v in value
    ):
        raise fail(key, expected, value)
    return [(float(x), float(y)) for x, y in value]


def _validate_polygon(value, key, fail):
    points = _points(value, key, fail, "a polygon: a list of [x, y] vertices")
    if len(points) < 3:
        raise fail(key, "a polygon with at least 3 vertices", value)
    import shapely  # only files with polygons pay for the import

    polygon = shapely.Polygon(points)
    if not polygon.is_valid or len(set(points)) < len(points):
        reason = shapely.is_valid_reason(polygon) if not polygon.is_valid else "a vertex repeats"
        raise fail(key, f"a simple polygon ({reason})")
    return polygon


def _validate_workspace(data, fail):
    import shapely  # only files with a workspace pay for the import

    workspace = data["workspace"]
    bounds = workspace["bounds"]
    if not (isinstance(bounds, list) and len(bounds) == 4 and all(_is_number(b) for b in bounds)):
        raise fail("workspace.bounds", "[xmin, ymin, xmax, ymax] numbers", bounds)
    xmin, ymin, xmax, ymax = bounds
    if not (xmin < xmax and ymin < ymax):
        raise fail("workspace.bounds", "xmin < xmax and ymin < ymax", bounds)
    if not isinstance(workspace["obstacles"], list):
        raise fail("workspace.obstacles", "a list of polygons", workspace["obstacles"])
    obstacles = [_validate_polygon(o, f"workspace.obstacles.{i}", fail) for i, o in enumerate(workspace["obstacles"])]

    def inside(x, y):
        return xmin <= x <= xmax and ymin <= y <= ymax

    if "entry" in data:
        entry = data["entry"]
        if not inside(entry["x"], entry["y"]):
            raise fail("entry", f"an entry inside workspace.bounds {bounds}")
        for i, polygon in enumerate(obstacles):
            if polygon.contains(shapely.Point(entry["x"], entry["y"])):
                raise fail("entry", f"an entry outside obstacle workspace.obstacles.{i}")
    if "target" in data:
        target = data["target"]
        if "polygon" in target:
            if "center" in target or "half_size" in target:
                raise fail("target", "either polygon or center and half_size, not both")
            vertices = list(_validate_polygon(target["polygon"], "target.polygon", fail).exterior.coords)
        else:
            for key in ("center", "half_size"):
                if key not in target:
                    raise fail(f"target.{key}", "a value (or give target.polygon)")
            (cx, cy), (hx, hy) = (
                _points([target[k]], f"target.{k}", fail, "[x, y] numbers")[0] for k in ("center", "half_size")
            )
            if hx <= 0 or hy <= 0:
                raise fail("target.half_size", "positive half sizes", target["half_size"])
            vertices = [(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)]
        if not all(inside(x, y) for x, y in vertices):
            raise fail("target", f"a target inside workspace.bounds {bounds}")
