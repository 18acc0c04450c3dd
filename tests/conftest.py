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
