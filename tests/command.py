"""The `needlejax` command as a user runs it, for the tests: a subprocess with the tests'
compilation cache, and where the repository is."""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COMMAND = [shutil.which("needlejax")] if shutil.which("needlejax") else [sys.executable, "-m", "needlejax"]


# One persistent compilation cache for every command these tests run (and none in ~/.cache).
CACHE = Path(tempfile.gettempdir()) / f"needlejax-test-cache-{os.getuid()}"


def run(*args, cwd=None, **env_changes):
    """The command as a subprocess; `result.wall` is its wall time, s."""
    # As a user runs it: the command sets up JAX's cache and Equinox's checks itself
    # (conftest.py sets them for the test processes).
    ours = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "EQX_ON_ERROR")
    env = {
        **{key: value for key, value in os.environ.items() if key not in ours},
        "PYTHONPATH": str(Path(__file__).parent),  # for "maps:collapsing"
        "NEEDLEJAX_CACHE_DIR": str(CACHE),
        **env_changes,
    }
    start = time.perf_counter()
    result = subprocess.run([*COMMAND, *map(str, args)], capture_output=True, text=True, env=env, cwd=cwd, timeout=600)
    result.wall = time.perf_counter() - start
    return result


def run_json(*args):
    result = run(*args, "--json")
    return result, json.loads(result.stdout)  # exactly one JSON object on stdout
