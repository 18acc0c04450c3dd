"""A warning, once, when the process nears Linux's limit on memory maps. XLA's CPU runtime
maps three to eight regions for each executable it keeps alive (eight for a solver's loop
with a runtime check), and Linux allows 65,530 per process (`vm.max_map_count`): a long
session that compiles thousands of shapes would die in a compilation, with no message
(`benchmarks/memory_maps.py`: near 8,100 solver-shaped executables). The library does not
free anything itself (that is the caller's choice); it says what to do."""

import warnings
from pathlib import Path

MAPS_LIMIT = 65_530
"""Linux's default `vm.max_map_count`."""
WARN_AT = 40_000
"""The count past which `check_memory_maps` warns."""
EVERY = 256
"""`check_memory_maps` reads the maps on one call in this many: the kernel writes the list
out on each read, about 1 µs a map (1.2 ms for 1,400, some 20 ms near the limit)."""
_MAPS = Path("/proc/self/maps")
_warned, _calls = False, 0


class MemoryMapsWarning(UserWarning):
    """The process holds so many memory maps that its next compilations may fail."""


def memory_maps() -> int | None:
    """How many memory maps this process holds (`/proc/self/maps`), `None` where unknown.

    Returns:
        The count.
    """
    try:
        with _MAPS.open("rb") as maps:
            return maps.read().count(b"\n")
    except OSError:  # not Linux, or no /proc
        return None


def check_memory_maps() -> None:
    """Warn once (`MemoryMapsWarning`) when the process holds more than `WARN_AT` memory
    maps; the maps are read on the first call and one in `EVERY` after it."""
    global _warned, _calls
    _calls += 1
    if _warned or (_calls - 1) % EVERY:
        return
    count = memory_maps()
    if count is not None and count > WARN_AT:
        _warned = True
        warnings.warn(
            f"this process holds {count:,} memory maps, and Linux allows {MAPS_LIMIT:,}: each compiled executable "
            "keeps three to eight, so compiling many more shapes will fail. Call jax.clear_caches() to release "
            "the executables no longer used (they compile again when next called).",
            MemoryMapsWarning, stacklevel=3,
        )  # fmt: skip
