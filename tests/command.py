"""The `needlejax` command for the tests: in this process (`cli.main`, what most tests use),
or as a user runs it, a subprocess with the tests' compilation cache; and where the
repository is."""

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import unittest.mock
from pathlib import Path

from needlejax.cli import main

ROOT = Path(__file__).resolve().parent.parent
COMMAND = [shutil.which("needlejax")] if shutil.which("needlejax") else [sys.executable, "-m", "needlejax"]


# One persistent compilation cache for every command these tests run (and none in ~/.cache):
# the folder conftest.py gave JAX, so that a run given its own (a cold run's) is cold here too.
CACHE = Path(
    os.environ.get("JAX_COMPILATION_CACHE_DIR") or Path(tempfile.gettempdir()) / f"needlejax-test-cache-{os.getuid()}"
)


def run(*args, cwd=None):
    """The command in this process, `cli.main(argv)`, its output captured as a subprocess's
    would be: `result.returncode`, `stdout`, `stderr`, and `wall`, its wall time, s. It
    shares the test process's JAX (64-bit, the tests' compilation cache)."""
    out, err = io.StringIO(), io.StringIO()
    before = os.getcwd()
    # The folder conftest.py gives JAX, and not our executable cache (see run_subprocess);
    # the environment is restored afterwards, whatever it held.
    settings = {"NEEDLEJAX_CACHE_DIR": str(CACHE), "NEEDLEJAX_EXECUTABLE_CACHE": "0"}
    start = time.perf_counter()
    with unittest.mock.patch.dict(os.environ, settings):
        try:
            if cwd is not None:
                os.chdir(cwd)
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = main([str(a) for a in args])
                except SystemExit as exit:  # argparse's refusals and --help
                    code = exit.code if isinstance(exit.code, int) else (0 if exit.code is None else 2)
        finally:
            os.chdir(before)
    result = subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())
    result.wall = time.perf_counter() - start
    return result


def run_subprocess(*args, cwd=None, **env_changes):
    """The command as a subprocess, as a user runs it; `result.wall` is its wall time, s.

    Without needlejax's own executable cache unless `NEEDLEJAX_EXECUTABLE_CACHE="1"` is
    given (tests/test_executables.py): it keys on needlejax's source, so after each edit it
    compiles each function afresh once, where JAX's cache would have served the unchanged
    ones; the other tests would pay for that on every edit."""
    # As a user runs it: the command sets up JAX's cache and Equinox's checks itself
    # (conftest.py sets them for the test processes).
    ours = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "EQX_ON_ERROR")
    env = {
        **{key: value for key, value in os.environ.items() if key not in ours},
        "PYTHONPATH": str(Path(__file__).parent),  # for "maps:collapsing"
        "NEEDLEJAX_CACHE_DIR": str(CACHE),
        "NEEDLEJAX_EXECUTABLE_CACHE": "0",
        **env_changes,
    }
    start = time.perf_counter()
    result = subprocess.run([*COMMAND, *map(str, args)], capture_output=True, text=True, env=env, cwd=cwd, timeout=600)
    result.wall = time.perf_counter() - start
    return result


def run_json(*args, in_subprocess: bool = False):
    """`run` (or `run_subprocess`) with `--json`, and the one JSON object it printed."""
    result = (run_subprocess if in_subprocess else run)(*args, "--json")
    return result, json.loads(result.stdout)  # exactly one JSON object on stdout


def refused(result, key: str) -> str:
    """The command failed cleanly on a bad input: exit status 2 and one line on standard
    error naming `key`, no traceback; the line, for more checks."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and len(lines) == 1 and key in lines[0], result.stderr
    return lines[0]
