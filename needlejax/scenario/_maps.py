"""The scenario files' map registry: the names a `[tissue] map` key may take, and how a
scenario finds a map class or factory of its own (`"package.module:name"`)."""

import dataclasses
import importlib
import inspect
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx

from .._custom_types import TissueMap
from .._registered.load import registered_map
from .._tissue import Breathing, Identity, LinearStretch, PeriodicStretch, Scale

BUILTIN_MAPS: dict[str, Callable[..., TissueMap]] = {
    "identity": Identity,
    "scale": Scale,
    "linear_stretch": LinearStretch,
    "periodic_stretch": PeriodicStretch,
    "identity3": Identity,
    "scale3": Scale,
    "periodic_stretch3": PeriodicStretch,
    "breathing": Breathing,
    "registered": registered_map,
}
"""The scenario files' map names and the classes they build. The maps are generic in the
dimension; the `3` names stay because scenario files use them."""


def resolve_map(name: str, near: str | Path | None = None) -> Callable[..., TissueMap]:
    """The map class or factory named `name`.

    A module that is not importable as it is is looked for in the working folder and in
    `near` (the scenario file's folder), which are then put on `sys.path`.

    Args:
        name: a built-in name (`BUILTIN_MAPS`) or `"package.module:name"`, where `name` is a
            Module class or a factory returning a map.
        near: a folder to look in too.

    Returns:
        The class or factory; calling it with the map's parameters gives the map.

    Raises:
        ValueError: when it cannot be found, with a readable message.
    """
    if name in BUILTIN_MAPS:
        return BUILTIN_MAPS[name]
    if ":" not in name:
        known = ", ".join(BUILTIN_MAPS)
        raise ValueError(f"unknown map {name!r}: expected one of {known} or 'module:name'")
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        folders = [str(Path.cwd())] + ([str(Path(near).resolve())] if near is not None else [])
        for folder in folders:
            if folder not in sys.path:
                sys.path.append(folder)
        module = _imported(module_name)
    except Exception as error:  # the user's module raised while it was imported
        raise ValueError(
            f"the map's module {module_name!r} raised on import ({type(error).__name__}: {error})"
        ) from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"module {module_name!r} has no callable {attr!r}")
    return factory


def _imported(module_name: str):
    """The module, or one line saying why not (its own exception, whatever it is)."""
    try:
        return importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"cannot import the map's module {module_name!r} ({error})") from None
    except Exception as error:  # the user's module raised while it was imported
        raise ValueError(
            f"the map's module {module_name!r} raised on import ({type(error).__name__}: {error})"
        ) from None


def map_parameters(factory: Callable[..., TissueMap]) -> dict[str, Any]:
    """The keyword parameters of a map class or factory and their defaults.

    Args:
        factory: a map class or factory.

    Returns:
        Parameter names and defaults (`inspect.Parameter.empty` where there is none).
    """
    signature = inspect.signature(factory)
    return {
        name: parameter.default
        for name, parameter in signature.parameters.items()
        if parameter.kind in (parameter.POSITIONAL_OR_KEYWORD, parameter.KEYWORD_ONLY)
    }


def static_parameters(factory: Callable[..., TissueMap]) -> set[str]:
    """The parameters of a map class that are static fields (`eqx.field(static=True)`, such
    as `PeriodicStretch.axis`): settings, not values that gradients or sweeps reach. A
    factory function may name its values instead, as `factory.smooth_parameters`
    (`registered_map`: only `scale`).

    Args:
        factory: a map class or factory.

    Returns:
        Their names (none for a factory that is not a Module class).
    """
    smooth = getattr(factory, "smooth_parameters", None)
    if smooth is not None:  # a factory that names its values: the rest are settings
        return set(map_parameters(factory)) - set(smooth)
    if not (isinstance(factory, type) and issubclass(factory, eqx.Module)):
        return set()
    return {field.name for field in dataclasses.fields(factory) if field.metadata.get("static", False)}
