"""`[tissue] map = "registered"`: the motion from registration files beside the scenario
(`docs/images.md`). Its keys are settings, file names and words, unlike the numeric
parameters of the other maps, so they are checked here; the map is read and checked over
the workspace's bounds once per process and scenario."""

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import InputError
from .._registered.load import DIRECTIONS, registered_map
from .._registered.map import RegisteredMap

NAME = "registered"
"""The `[tissue] map` value."""

KEYS = ("transforms", "period", "start", "times", "periodic", "direction", "scale", "unit", "min_determinant")
"""The `[tissue]` keys of a registered map (besides `map`)."""


def _paths(entry: Any, key: str, fail) -> list[str] | str:
    if isinstance(entry, str):
        return entry
    if isinstance(entry, list) and entry and all(isinstance(item, str) for item in entry):
        return entry
    raise fail(key, "a file name, or a list of file names composed as ITK composes them", entry)


def check(table: dict[str, Any], fail, source: str, bounds: list[float] | None, dimension: int) -> None:
    """Check the keys of a registered `[tissue]` table, then read and check the map.

    Args:
        table: the `[tissue]` table.
        fail: the scenario's error builder, `fail(key, expected, got)`.
        source: the scenario file, whose folder the file names are relative to.
        bounds: `workspace.bounds` as the file gives them, if any.
        dimension: the scenario's, 2 or 3.

    Raises:
        ScenarioError: naming the key and, for a file, the file.
    """
    for key in table:
        if key != "map" and key not in KEYS:
            raise fail(f"tissue.{key}", f"a key of the registered map ({', '.join(KEYS)})")
    if "transforms" not in table:
        raise fail("tissue.transforms", "a value: one transform file (or list of files) per phase")
    transforms = table["transforms"]
    if not isinstance(transforms, list) or not transforms:
        raise fail("tissue.transforms", "a list with one transform file (or list of files) per phase", transforms)
    folder = Path(source).parent
    for k, entry in enumerate(transforms):
        for name in [entry] if isinstance(_paths(entry, f"tissue.transforms.{k}", fail), str) else entry:
            if not (folder / name).is_file():
                raise fail(f"tissue.transforms.{k}", "an existing file (relative to the scenario)", name)
    for key in ("period", "start", "scale", "min_determinant"):
        if key in table and not (_number(table[key])):
            raise fail(f"tissue.{key}", "a finite number", table[key])
    if "period" in table and table["period"] <= 0:
        raise fail("tissue.period", "a positive period (s)", table["period"])
    if "times" in table and not (isinstance(table["times"], list) and all(map(_number, table["times"]))):
        raise fail("tissue.times", "a list of times (s), one per phase", table["times"])
    if "periodic" in table and not isinstance(table["periodic"], bool):
        raise fail("tissue.periodic", "true or false", table["periodic"])
    if "direction" in table and table["direction"] not in DIRECTIONS:
        raise fail("tissue.direction", f"one of {', '.join(DIRECTIONS)}", table["direction"])
    if "unit" in table and table["unit"] not in ("mm", "cm"):
        raise fail("tissue.unit", "mm or cm", table["unit"])
    try:
        psi = build(table, source, bounds)
    except InputError as error:
        key, _, index = error.argument.removeprefix("registered_map").lstrip(": ").partition("[")
        key = f"tissue.{key or 'transforms'}"
        message = str(error).split(": expected ", 1)[-1]
        if index:  # name the phase's file
            k = int(index.rstrip("]"))
            key, message = f"{key}.{k}", f"{message} (in {transforms[k]})"
        raise fail(key, message) from None
    except ImportError as error:
        raise fail("tissue.map", str(error)) from None
    except (RuntimeError, ValueError) as error:  # SimpleITK's own, on a file it cannot evaluate
        message = str(error).strip().splitlines()[-1] if str(error).strip() else type(error).__name__
        raise fail("tissue.transforms", f"transforms SimpleITK can evaluate ({message})") from None
    if psi.dimension != dimension:
        raise fail(
            "tissue.transforms", f"{dimension}D transforms for a {dimension}D scenario (the files are {psi.dimension}D)"
        )


def build(table: dict[str, Any], source: str, bounds: list[float] | None) -> RegisteredMap:
    """The registered map of a `[tissue]` table, read once per process for the same files.

    Args:
        table: the `[tissue]` table (`transforms` relative to the scenario file).
        source: the scenario file.
        bounds: `workspace.bounds` as the file gives them (`[mins…, maxs…]`, cm), if any.

    Returns:
        The map, checked over the bounds when there are any.
    """
    folder = Path(source).parent.resolve()
    transforms = tuple(
        str(folder / entry) if isinstance(entry, str) else tuple(str(folder / name) for name in entry)
        for entry in table["transforms"]
    )
    stamps = tuple(_stamp(entry) for entry in transforms)
    settings = tuple(sorted((k, _hashable(v)) for k, v in table.items() if k not in ("map", "transforms")))
    return _read(transforms, stamps, settings, None if bounds is None else tuple(bounds))


@functools.lru_cache(maxsize=8)
def _read(transforms, stamps, settings, bounds) -> RegisteredMap:
    del stamps  # part of the key only: an edited file is read again
    settings = dict(settings)
    if "times" in settings:
        settings["times"] = list(settings["times"])
    if bounds is not None:
        d = len(bounds) // 2
        settings["bounds"] = np.array([bounds[:d], bounds[d:]]).T
    return registered_map([list(entry) if isinstance(entry, tuple) else entry for entry in transforms], **settings)


def _stamp(entry) -> tuple:
    names = [entry] if isinstance(entry, str) else entry
    return tuple(Path(name).stat().st_mtime_ns for name in names)


def _hashable(value):
    return tuple(value) if isinstance(value, list) else value


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
