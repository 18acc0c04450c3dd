"""`[workspace] labels = "…"`: obstacles and a target from a label image beside the scenario
(`docs/images.md`). Its keys are a file name, label values and a unit, unlike the lists of
shapes of the other workspaces, so they are checked here; the image is read once per process
for the same file and keys, when the file is read."""

import functools
import json
import math
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from .._errors import InputError
from .._geometry import (
    LabelWorkspace,
    check_spatial_workspace,
    check_workspace,
    rectangle,
    spatial_workspace,
    workspace,
)
from .._registered.labels import image_bounds, label_workspace

KEYS = {
    2: ("labels", "obstacles", "bounds", "unit"),
    3: ("labels", "obstacles", "spheres", "capsules", "bounds", "unit"),
}
"""The `[workspace]` keys beside a label image, by dimension: `obstacles` are label values
(and, in 2D, polygons beside them)."""

TARGET_KEYS = {2: ("center", "half_size", "polygon"), 3: ("center", "radius")}
"""The `[target]` keys of an analytic target, in place of `label`."""


def labelled(data: dict[str, Any]) -> bool:
    """Whether a scenario's `[workspace]` is a label image.

    Args:
        data: the scenario's tables.

    Returns:
        Whether it has `workspace.labels`.
    """
    return isinstance(data.get("workspace"), dict) and "labels" in data["workspace"]


def check(data: dict[str, Any], fail, source: str, dimension: int) -> None:
    """Check a labelled `[workspace]` and its `[target]`, fill the default bounds, then read
    the image and build the workspace.

    Args:
        data: the scenario's tables; `workspace.bounds` is filled in when missing.
        fail: the scenario's error builder, `fail(key, expected, got)`.
        source: the scenario file, whose folder the image's name is relative to.
        dimension: the scenario's, 2 or 3.

    Raises:
        ScenarioError: naming the key and, for the image, the file.
    """
    table = data["workspace"]
    for key in table:
        if key not in KEYS[dimension]:
            raise fail(f"workspace.{key}", f"a key of a labelled [workspace] ({', '.join(KEYS[dimension])})")
    name = table["labels"]
    path = Path(source).parent / str(name)
    if not isinstance(name, str) or not path.is_file():
        raise fail("workspace.labels", "an existing label image file (relative to the scenario)", name)
    unit = table.setdefault("unit", "mm")
    if unit not in ("mm", "cm"):
        raise fail("workspace.unit", "mm or cm", unit)
    obstacles = table.setdefault("obstacles", [])
    if not isinstance(obstacles, list) or not all(_label(v) or (dimension == 2 and _polygon(v)) for v in obstacles):
        shapes = "label values (integers), and polygons [[x, y], …]" if dimension == 2 else "label values (integers)"
        raise fail("workspace.obstacles", shapes, obstacles)
    if dimension == 3:
        for key in ("spheres", "capsules"):
            table.setdefault(key, [])
    target = data.get("target", {})
    if "label" in target:
        if set(target) != {"label"}:
            raise fail("target", "either label or an analytic target, not both", sorted(target))
        if not _label(target["label"]):
            raise fail("target.label", "a label value (an integer)", target["label"])
    else:
        for key in target:
            if key not in TARGET_KEYS[dimension]:
                raise fail(f"target.{key}", f"a key of [target] (label, {', '.join(TARGET_KEYS[dimension])})")
    if not target:
        raise fail("[target]", "a target beside workspace.labels: label = L, or an analytic one")
    try:
        extent = image_bounds(str(path), unit)
        if len(extent) != 2 * dimension:
            raise fail(
                "workspace.labels",
                f"a {dimension}D image for a {dimension}D scenario ({name} is {len(extent) // 2}D)",
            )
        table.setdefault("bounds", extent)
        _check_analytic(data, dimension)
        space = build(data, source)
    except InputError as error:
        raise fail(_key(error.argument, data), f"{error.expected}{_in(error.argument, name)}") from None
    except ImportError as error:
        raise fail("workspace.labels", str(error)) from None
    except RuntimeError as error:  # SimpleITK's own, on a file it cannot read
        raise fail("workspace.labels", f"an image SimpleITK can read ({name})") from error
    entry = data.get("entry")
    if isinstance(entry, dict) and all(_finite(entry.get(c)) for c in "xyz"[:dimension]):
        point = [float(entry[c]) for c in "xyz"[:dimension]]
        bounds = table["bounds"]
        if not all(bounds[a] <= point[a] <= bounds[dimension + a] for a in range(dimension)):
            raise fail("entry", f"an entry inside workspace.bounds {bounds}")
        if float(space.point_clearance(jnp.asarray(point))) < 0:
            raise fail("entry", f"an entry outside the obstacles (labels {list(obstacle_labels(table))} of {name})")


def _key(argument: str, data) -> str:
    """A library check's argument as the file's key."""
    table = data["workspace"]
    names = {
        "labels": "workspace.labels",
        "obstacles": "workspace.obstacles",
        "bounds": "workspace.bounds",
        "unit": "workspace.unit",
        "target": "target.label",
    }
    if argument.startswith("label_workspace: "):
        return names[argument.removeprefix("label_workspace: ")]
    if argument == "workspace.target":  # the analytic target's own check
        return "target"
    if argument.startswith("workspace.obstacles.") and len(table["bounds"]) == 4:
        # an index among the polygons alone, as the file counts them among the labels too
        head, _, rest = argument.removeprefix("workspace.obstacles.").partition(".")
        where = [j for j, v in enumerate(table["obstacles"]) if not _label(v)][int(head)]
        return f"workspace.obstacles.{where}" + (f".{rest}" if rest else "")
    return argument


def _in(argument: str, name: str) -> str:
    """Where a message about the image names its file."""
    return f" (in {name})" if argument.startswith("label_workspace: ") else ""


def obstacle_labels(table) -> tuple[int, ...]:
    """The obstacle label values of a labelled `[workspace]`.

    Args:
        table: the `[workspace]` table.

    Returns:
        Its `obstacles` that are integers.
    """
    return tuple(v for v in table["obstacles"] if _label(v))


def _polygons(table) -> list:
    """The analytic polygons among a planar labelled `[workspace]`'s `obstacles`."""
    return [v for v in table["obstacles"] if not _label(v)]


def build(data: dict[str, Any], source: str) -> LabelWorkspace:
    """The workspace of a checked labelled scenario, read once per process for the same file.

    Args:
        data: the scenario's tables (`workspace.labels` relative to the scenario file).
        source: the scenario file.

    Returns:
        The `LabelWorkspace`.
    """
    table, target = data["workspace"], data.get("target", {})
    path = (Path(source).parent / table["labels"]).resolve()
    tables = json.dumps({"workspace": table, "target": target}, sort_keys=True)
    return _read(str(path), path.stat().st_mtime_ns, tables)


@functools.lru_cache(maxsize=8)
def _read(path: str, stamp: int, tables: str) -> LabelWorkspace:
    del stamp  # part of the cache's key only: an edited file is read again
    data = json.loads(tables)
    table, target = data["workspace"], data["target"]
    analytic = _analytic(data, len(table["bounds"]) // 2)
    labels = obstacle_labels(table)
    return label_workspace(
        path,
        obstacles=labels,
        target=target.get("label"),
        bounds=table["bounds"],
        unit=table["unit"],
        workspace=analytic,
    )


def _analytic(data, dimension):
    """The analytic shapes beside the labels, as a workspace of the bounds (its target the
    file's analytic one; the box itself, unused, when the target is a label)."""
    table, target = data["workspace"], data.get("target", {})
    bounds = table["bounds"]
    if dimension == 3:
        if not (table["spheres"] or table["capsules"] or target.keys() - {"label"}):
            return None
        return spatial_workspace(bounds, table["spheres"], table["capsules"], None if "label" in target else target)
    polygons = _polygons(table)
    if not polygons and "label" in target:
        return None
    return workspace(bounds, polygons, _outline(target, bounds))


def _check_analytic(data, dimension):
    """The analytic shapes' own checks, under the file's keys."""
    table, target = data["workspace"], data.get("target", {})
    if dimension == 3:
        analytic = None if "label" in target else target
        check_spatial_workspace(table["bounds"], table["spheres"], table["capsules"], analytic)
        return
    polygons = _polygons(table)
    check_workspace(table["bounds"], polygons, None if "label" in target else _outline(target, None))


def _outline(target, bounds):
    """A planar target's outline; the bounds' box for a label target (a placeholder)."""
    if "label" in target:
        xmin, ymin, xmax, ymax = bounds
        return [[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]]
    return target["polygon"] if "polygon" in target else rectangle(target["center"], target["half_size"])


def _label(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _polygon(value) -> bool:
    return isinstance(value, list) and all(
        isinstance(v, list) and len(v) == 2 and all(_finite(c) for c in v) for v in value
    )


def _finite(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
