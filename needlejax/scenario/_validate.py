"""Reading scenario files (TOML): loading, `--set` overrides and validation.

Everything a user can get wrong is caught here, before any rollout or plan runs, as a
`ScenarioError` whose one-line message names the file, the key and what was expected
(`docs/scenarios.md`). Polygon validity (simple, at least 3 vertices, no
self-intersection) is shapely's.
"""

import copy
import inspect
import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import jax

from .._errors import InputError
from .._geometry import check_spatial_workspace, check_workspace
from .._optimize import FREE_VALUES, LEAST_SQUARES, PLANAR_VALUES, SPATIAL_VALUES, UNTIL
from .._planning import GOAL_TESTS, STOP_RULES, PlannerConfig
from .._uncertainty import NOISE_SOURCES
from . import _labels, _registered
from ._maps import map_parameters, resolve_map, static_parameters
from ._scenario import Scenario
from ._schema import (
    _NUMBER,
    _REQUIRED,
    _SCHEMA,
    _SECTIONS,
    _SEGMENT_2D,
    _SEGMENT_3D,
    _SPATIAL,
    _WORKSPACE_3D,
    OBJECTIVES,
    OPTIMIZE_MODES,
    OPTIMIZERS,
    ROBUST_OPTIMIZERS,
    SOLVER_METHODS,
    ScenarioError,
    _choices,
    _did_you_mean,
    _is_integer,
    _is_number,
)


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


_EXCLUSIVE = ({"planner.segment_time", "planner.segment_times"},)
"""Keys of which a file gives one at most; setting one by `--set` drops the other."""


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
        # One of two exclusive keys replaces the other: --set planner.segment_times=[2, 4]
        # on a file that sets segment_time.
        for pair in _EXCLUSIVE:
            if key in pair:
                for other in pair - {key}:
                    node.pop(other.rsplit(".", 1)[1], None)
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
    if three and "angle" in data["entry"]:  # a 2D scenario given a z (by --set, say)
        raise fail(
            "entry.z",
            "no z beside angle: z makes the scenario 3D, whose [entry] takes direction = [dx, dy, dz] and "
            "bevel = [bx, by, bz] in place of angle, and whose [insertion], [workspace] and [target] are 3D too "
            "(scenarios/plan3d_lung.toml is one)",
            data["entry"]["z"],
        )
    schemas = _SCHEMA | _SPATIAL if three else _SCHEMA
    labelled = _labels.labelled(data)  # its [workspace], and a target label, checked by _labels
    if "label" in data.get("target", {}) and not labelled:
        raise fail("workspace.labels", "a label image: target.label is a label of it")
    for section, schema in schemas.items():
        if section not in data:
            continue
        if labelled and (section == "workspace" or (section == "target" and "label" in data[section])):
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
        _validate_spatial_entry(data["entry"], fail)
        if "target" in data and "label" not in data["target"]:
            _validate_spatial_target(data["target"], fail)
    if "tissue" in data:
        _validate_tissue(data["tissue"], fail, source, 3 if three else 2)
    if "insertion" in data:
        _validate_segments(data["insertion"]["segments"], fail, three)
    if "solver" in data:
        _validate_solver(data["solver"], fail)
    if "planner" in data:
        _validate_planner(data["planner"], fail, 3 if three else 2)
    if labelled:
        if not three and "target" in data and "label" not in data["target"]:
            _target_vertices(data["target"], fail)
        _labels.check(data, fail, source, 3 if three else 2)
    elif "workspace" in data:
        (_validate_spatial_workspace if three else _validate_workspace)(data, fail)
    if "optimize" in data:
        _validate_optimize(data["optimize"], fail, 3 if three else 2)
        if data["optimize"]["objective"] == "robust" and "uncertainty" not in data:
            raise fail("[uncertainty]", 'optimize.objective = "robust" needs the noise it is robust to')
    if "uncertainty" in data:
        _validate_uncertainty(data, fail, source, 3 if three else 2)
    if data.get("tissue", {}).get("map") == _registered.NAME:  # read once the bounds are known good
        bounds = data.get("workspace", {}).get("bounds")
        _registered.check(data["tissue"], fail, source, bounds, 3 if three else 2)
    return Scenario(data=data, source=source)


def _validate_spatial_entry(entry, fail):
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


def _validate_spatial_target(target, fail):
    center = target["center"]
    if not (isinstance(center, list) and len(center) == 3 and all(_is_number(c) for c in center)):
        raise fail("target.center", "[x, y, z] finite numbers", center)
    if target["radius"] <= 0:
        raise fail("target.radius", "a positive radius (cm)", target["radius"])


def _validate_tissue(table, fail, source, dimension):
    if "map" not in table:
        raise fail("tissue.map", "a value (this key is required)")
    if not isinstance(table["map"], str):
        raise fail("tissue.map", "a map name or 'module:factory'", table["map"])
    if table["map"] == _registered.NAME:  # files and settings, checked once the workspace is
        return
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
    keys, shape = (_SEGMENT_3D, "{duration, roll, spin, duty}") if three else (_SEGMENT_2D, "{bevel, duration, duty}")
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
                raise fail(f"{key}.{name}", "a key of a planar segment (bevel, duration, duty); roll and spin belong to "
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
        duty = segment.get("duty", 0.0)
        if not _is_number(duty) or not 0 <= duty <= 1:
            raise fail(f"{key}.duty", "a duty cycle in [0, 1] (0: the full curvature, 1: straight)", duty)
        if three and duty > 0 and segment["spin"] != 0:
            raise fail(f"{key}.duty", "no duty on a spinning segment (spin ≠ 0): duty cycling is the fast-spin limit",
                       duty)  # fmt: skip
        duration = segment.get("duration")
        if not _is_number(duration):
            raise fail(f"{key}.duration", "a number of seconds", duration)
        if duration <= 0:
            raise fail(f"{key}.duration", "a positive duration (s)", duration)


def _validate_solver(table, fail):
    if "method" in table and table["method"] not in SOLVER_METHODS:
        raise fail("solver.method", _choices(SOLVER_METHODS), table["method"])
    for key in ("saves", "max_steps", "steps"):
        if not _is_integer(table[key]) or table[key] < 1:
            raise fail(f"solver.{key}", "a positive integer", table[key])
    for key in ("rtol", "atol"):
        if table[key] <= 0:
            raise fail(f"solver.{key}", "a positive tolerance", table[key])


def _validate_planner(table, fail, dimension=2):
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
    if table["goal"] not in GOAL_TESTS:
        raise fail("planner.goal", _choices(GOAL_TESTS), table["goal"])
    if not 0 <= table["goal_bias"] <= 1:
        raise fail("planner.goal_bias", "a probability in [0, 1]", table["goal_bias"])
    if table["clearance"] < 0:
        raise fail("planner.clearance", "a non-negative distance (cm)", table["clearance"])
    if table["stop"] not in STOP_RULES:
        raise fail("planner.stop", _choices(STOP_RULES), table["stop"])
    rolls = table.get("rolls")
    if dimension == 2 and rolls not in (None, 2):
        raise fail("planner.rolls", "2 or no value in a planar scenario (its children are the bevels ±1)", rolls)
    duties = table["duties"]
    if not isinstance(duties, list) or not all(_is_number(u) for u in duties):
        raise fail("planner.duties", "a non-empty list of distinct duty cycles in [0, 1]", duties)
    try:  # the limits PlannerConfig itself puts on its counts (they live in int32 arrays)
        PlannerConfig(
            iterations=table["iterations"], batch=table["batch"], stop=table["stop"], goal=table["goal"],
            steps=table["steps"], capacity=table.get("capacity"), rolls=rolls, duties=tuple(duties),
        )  # fmt: skip
    except InputError as error:
        key = error.argument.removeprefix("PlannerConfig.")
        raise fail(f"planner.{key}", error.expected, table.get(key)) from None


def _validate_uncertainty(data, fail, source, dimension):
    table = data["uncertainty"]
    for key in (f"{source}_sd" for source in NOISE_SOURCES):
        if table[key] < 0:
            raise fail(f"uncertainty.{key}", "a non-negative standard deviation", table[key])
    wrong = ("direction_sd", "roll_sd") if dimension == 2 else ("angle_sd",)
    for key in wrong:
        if table[key] != 0:
            other = "angle_sd (rad) in a planar scenario" if key != "angle_sd" else "direction_sd in a 3D scenario"
            raise fail(
                f"uncertainty.{key}",
                f"0 or no value: it perturbs the other dimension's entry (use {other})",
                table[key],
            )
    if not _is_integer(table["samples"]) or not 1 <= table["samples"] <= 2**31:
        raise fail("uncertainty.samples", "a positive integer", table["samples"])
    if not _is_integer(table["seed"]) or not 0 <= table["seed"] < 2**31:
        raise fail("uncertainty.seed", "an integer in [0, 2^31)", table["seed"])
    if not _is_integer(table["candidates"]) or not 1 <= table["candidates"] <= 2**16:
        raise fail("uncertainty.candidates", "a positive integer (goal nodes to judge)", table["candidates"])
    if table["temperature"] <= 0:
        raise fail("uncertainty.temperature", "a positive temperature (cm)", table["temperature"])
    spread = table["tissue_sd"]
    if not isinstance(spread, dict):
        raise fail("uncertainty.tissue_sd", "a table {parameter = relative deviation}", spread)
    tissue = data.get("tissue")
    if spread and tissue is None:
        raise fail("uncertainty.tissue_sd", "a [tissue] section whose parameters it names")
    if tissue is not None:
        factory = resolve_map(tissue["map"], near=Path(source).parent)
        numeric = [k for k in map_parameters(factory) if k not in static_parameters(factory)]
        for key, value in spread.items():
            if key not in numeric:
                raise fail(
                    f"uncertainty.tissue_sd.{key}",
                    f"a numeric parameter of map {tissue['map']!r} ({', '.join(numeric) or 'none'})",
                )
            if not _is_number(value) or value < 0:
                raise fail(f"uncertainty.tissue_sd.{key}", "a non-negative relative standard deviation", value)


def _validate_optimize(table, fail, dimension=2):
    if table["mode"] not in OPTIMIZE_MODES:
        raise fail("optimize.mode", _choices(OPTIMIZE_MODES), table["mode"])
    other = PLANAR_VALUES if dimension == 3 else SPATIAL_VALUES
    names = [name for name in FREE_VALUES if name not in other]
    free = table["free"]
    if not isinstance(free, list) or not free:
        raise fail("optimize.free", f"a non-empty list of {', '.join(names)}", free)
    for index, name in enumerate(free):
        if name in other:
            why = "is planar: entry.direction turns a 3D entry" if dimension == 3 else "belongs to 3D scenarios"
            raise fail(f"optimize.free.{index}", f"a free value of a {dimension}D scenario ({name} {why})", name)
        if name not in names:
            raise fail(f"optimize.free.{index}", f"one of {', '.join(names)}", name)
    if len(set(free)) < len(free):
        raise fail("optimize.free", "each free value once", free)
    for key in ("angle_range", "time_range"):
        value = table[key]
        if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
            raise fail(f"optimize.{key}", "[lo, hi] numbers", value)
        if value[0] >= value[1]:
            raise fail(f"optimize.{key}", "lo < hi", value)
    if not 0 < table["direction_cone"] < math.pi / 2:
        raise fail("optimize.direction_cone", "an angle in (0, π/2) rad", table["direction_cone"])
    shape = "[[x0, y0, z0], [x1, y1, z1]]" if dimension == 3 else "[[x0, y0], [x1, y1]]"
    if "entry_edge" in table:
        edge = _points(table["entry_edge"], "optimize.entry_edge", fail, shape, dimension)
        if len(edge) != 2 or edge[0] == edge[1]:
            raise fail("optimize.entry_edge", f"two distinct points {shape}", table["entry_edge"])
    elif "entry.along" in free:
        raise fail("optimize.entry_edge", f"a segment {shape} (entry.along is free)")
    for key in ("starts", "steps"):
        if not _is_integer(table[key]) or table[key] < 1:
            raise fail(f"optimize.{key}", "a positive integer", table[key])
    if table["optimizer"] not in OPTIMIZERS:
        raise fail("optimize.optimizer", _choices(OPTIMIZERS), table["optimizer"])
    if "learning_rate" in table and (not _is_number(table["learning_rate"]) or table["learning_rate"] <= 0):
        raise fail("optimize.learning_rate", "a positive learning rate", table["learning_rate"])
    until = table.get("until")
    if until is not None and until not in UNTIL:
        raise fail("optimize.until", _choices(UNTIL), until)
    if until == "first" and table["optimizer"] not in LEAST_SQUARES:
        raise fail("optimize.until", f"'all' for optimizer {table['optimizer']!r} (it has no convergence)", until)
    if not _is_integer(table["seed"]) or not 0 <= table["seed"] < 2**31:
        raise fail("optimize.seed", "an integer in [0, 2^31)", table["seed"])
    if table["objective"] not in OBJECTIVES:
        raise fail("optimize.objective", _choices(OBJECTIVES), table["objective"])
    name = table.get("robust_optimizer", ROBUST_OPTIMIZERS[0])
    if name not in ROBUST_OPTIMIZERS:
        why = " (least squares does not apply to a probability)" if name in LEAST_SQUARES else ""
        raise fail("optimize.robust_optimizer", _choices(ROBUST_OPTIMIZERS) + why, name)
    for key, most in (("robust_steps", 2**20), ("robust_samples", 2**24)):
        if key in table and (not _is_integer(table[key]) or not 1 <= table[key] <= most):
            raise fail(f"optimize.{key}", "a positive integer", table[key])
    rate = table.get("robust_learning_rate")
    if rate is not None and (not _is_number(rate) or rate <= 0):
        raise fail("optimize.robust_learning_rate", "a positive learning rate", rate)


def ignored_optimize_keys(table) -> list[str]:
    """The `[optimize]` keys the file gives that its optimizer does not use, each with why:
    what `needlejax optimize` warns about.

    Args:
        table: the file's `[optimize]` table, as given (defaults not filled in).

    Returns:
        One message per unused key.
    """
    messages = []
    name = table.get("optimizer", OPTIMIZERS[0])
    if "learning_rate" in table and name in (*LEAST_SQUARES, "lbfgs"):
        why = "a least-squares solver needs none" if name in LEAST_SQUARES else "its line search chooses the step"
        messages.append(f"optimize.learning_rate is not used by optimizer {name!r} ({why})")
    if "until" in table and table.get("mode", OPTIMIZE_MODES[0]) != "aim":
        messages.append('optimize.until is not used: it ends mode "aim"\'s batch of starts')
    if table.get("objective", OBJECTIVES[0]) != "robust":
        messages += [
            f'optimize.{key} is not used: it configures objective = "robust"'
            for key in _SCHEMA["optimize"]
            if key.startswith("robust_") and key in table
        ]
    return messages


def _validate_spatial_workspace(data, fail):
    """The library's own check (`check_spatial_workspace`), its messages under the file's
    keys; and the entry inside the box, outside every obstacle."""
    table = data["workspace"]
    for key in ("spheres", "capsules"):
        if not isinstance(table[key], list) or not all(isinstance(item, dict) for item in table[key]):
            raise fail(f"workspace.{key}", _WORKSPACE_3D[key][0], table[key])
        known = ("center", "radius") if key == "spheres" else ("a", "b", "radius")
        for i, item in enumerate(table[key]):
            for name in item:
                if name not in known:
                    raise fail(f"workspace.{key}.{i}.{name}", f"a key of a {key[:-1]} ({', '.join(known)})")
    entry = data.get("entry")
    try:
        check_spatial_workspace(
            table["bounds"], table["spheres"], table["capsules"], data.get("target"),
            entry=None if entry is None else [entry["x"], entry["y"], entry["z"]],
        )  # fmt: skip
    except InputError as error:
        raise fail(error.argument, error.expected) from None


def _points(value, key, fail, expected, dimension=2):
    if not isinstance(value, list) or not all(
        isinstance(v, list) and len(v) == dimension and all(_is_number(c) for c in v) for v in value
    ):
        raise fail(key, expected, value)
    return [tuple(float(c) for c in v) for v in value]


def _validate_workspace(data, fail):
    import shapely  # only files with a workspace pay for the import

    workspace = data["workspace"]
    bounds = workspace["bounds"]
    if not (isinstance(bounds, list) and len(bounds) == 4 and all(_is_number(b) for b in bounds)):
        raise fail("workspace.bounds", "[xmin, ymin, xmax, ymax] numbers", bounds)
    xmin, ymin, xmax, ymax = bounds
    if not isinstance(workspace["obstacles"], list):
        raise fail("workspace.obstacles", "a list of polygons", workspace["obstacles"])
    for i, obstacle in enumerate(workspace["obstacles"]):
        _points(obstacle, f"workspace.obstacles.{i}", fail, "a polygon: a list of [x, y] vertices")
    _check_workspace(bounds, workspace["obstacles"], None, fail)
    obstacles = [shapely.Polygon(o) for o in workspace["obstacles"]]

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
        vertices = _target_vertices(target, fail)
        _check_workspace(
            bounds, workspace["obstacles"], vertices, fail, "target.polygon" if "polygon" in target else "target"
        )


def _target_vertices(target, fail):
    """A planar `[target]`'s outline: its polygon, or the box of `center` and `half_size`."""
    if "polygon" in target:
        if "center" in target or "half_size" in target:
            raise fail("target", "either polygon or center and half_size, not both")
        return _points(target["polygon"], "target.polygon", fail, "a polygon: a list of [x, y] vertices")
    for key in ("center", "half_size"):
        if key not in target:
            raise fail(f"target.{key}", "a value (or give target.polygon)")
    (cx, cy), (hx, hy) = (
        _points([target[k]], f"target.{k}", fail, "[x, y] numbers")[0] for k in ("center", "half_size")
    )
    if hx <= 0 or hy <= 0:
        raise fail("target.half_size", "positive half sizes", target["half_size"])
    return [(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)]


def _check_workspace(bounds, obstacles, target, fail, target_key="target"):
    """The library's own check (`check_workspace`), its messages under the file's keys."""
    try:
        check_workspace(bounds, obstacles, target)
    except InputError as error:
        key = target_key if error.argument == "workspace.target" else error.argument
        raise fail(key, error.expected) from None
