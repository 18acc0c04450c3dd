import gc
import os
import tempfile
from pathlib import Path

# One persistent compilation cache for the whole run: the test workers, the notebooks'
# kernels and the command's subprocesses (tests/command.py gives it the same folder) then
# compile each function of each shape once, not once per process. JAX reads these when it
# is imported, and caches no executable holding a host callback, which Equinox's runtime
# checks are: as under the command line, they report NaN instead (the rollouts report
# their failures as statuses anyway).
CACHE = Path(tempfile.gettempdir()) / f"needlejax-test-cache-{os.getuid()}"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

# The library never flips this; the tests and the command line do.
jax.config.update("jax_enable_x64", True)


# Run for tens of seconds each: scheduled first, so that the two workers finish together
# rather than one waiting on a notebook started last.
LONGEST_FIRST = (".ipynb", "test_scaling.py")


def pytest_collection_modifyitems(items):
    """The notebooks are slow; they and the device tests start first."""
    for item in items:
        if str(item.path).endswith(".ipynb"):
            item.add_marker("slow")
    items.sort(key=lambda item: not str(item.path).endswith(LONGEST_FIRST))  # stable: otherwise in order


# XLA's CPU runtime maps three to eight memory regions for each executable alive, and Linux
# allows a process 65,530 (`vm.max_map_count`): past that an mmap inside XLA fails and the
# worker dies of a segmentation fault, in a compilation or while serialising one for the
# persistent cache. A test worker keeps thousands of executables alive (JAX's caches and
# `needlejax.runs._compiled`'s) and reached 55,000 maps in a full run; so past this many, the
# executables are dropped (the persistent cache compiles them again quickly).
MAPS_BEFORE_FORGETTING = 20_000


def _maps() -> int:
    try:
        with open("/proc/self/maps", "rb") as maps:
            return maps.read().count(b"\n")
    except OSError:  # not Linux: no such limit to watch
        return 0


def pytest_runtest_teardown(item):
    """After a test, drop the compiled executables if the process maps too many regions."""
    if _maps() > MAPS_BEFORE_FORGETTING:
        from needlejax.runs._compiled import forget_compiled

        forget_compiled()
        gc.collect()
