"""Executables kept on disk between processes (`needlejax.runs._executables`): the key changes
with anything that changes the program, is refused for what another process could not be
trusted to mean alike, and a second process reads what the first wrote, with the same
answers."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from command import CACHE, ROOT, run_subprocess

import needlejax as nj
from needlejax import cli
from needlejax._rollout.rollout import _endpoint
from needlejax.runs import _executables
from needlejax.runs._compiled import compiled, forget_compiled

TIMES = ("compile_seconds", "seconds")


def _arguments(psi=None, steps=8):
    psi = nj.PeriodicStretch(1.0, 0.5) if psi is None else psi
    controls = nj.controls([(1, 4.0), (-1, 3.0)])
    t0, floor = jnp.asarray(0.0), jnp.asarray(1e-6)
    return (psi, nj.Needle(0.05, 1.0), controls, jnp.zeros(3), t0, nj.FixedStep(steps), floor)


def _key(*args, **kwargs):
    return _executables._key(_endpoint, args, kwargs)


def test_the_key_follows_shapes_static_values_and_where_arrays_are():
    args = _arguments()
    assert _key(*args) == _key(*_arguments())  # the same program: one key
    assert _key(*args) != _key(*_arguments(steps=16))  # a static value
    assert _key(*args) != _key(*_arguments(psi=nj.PeriodicStretch(1.0, 0.5, axis=1)))  # a static field
    as_float32 = jax.tree.map(lambda x: x.astype(jnp.float32) if eqx.is_array(x) else x, args)
    assert _key(*args) != _key(*as_float32)  # a dtype
    two = (args[0], args[1], nj.controls([(1, 4.0), (-1, 3.0), (1, 1.0)]), *args[3:])
    assert _key(*args) != _key(*two)  # a shape
    # None where an array was, and an array where None was: the same leaves, another program.
    assert _key(jnp.ones(2), None) != _key(None, jnp.ones(2))


class _UsersMap(eqx.Module):
    """A map of the user's own: its code may change between processes under one name."""

    def __call__(self, p, t):
        return p


def test_what_another_process_may_not_mean_alike_has_no_key():
    def psi(p, t):  # a closure, and a plain function of the user's
        return p

    assert _key(*_arguments(psi=psi)) is None
    assert _key(*_arguments(psi=_UsersMap())) is None
    assert _key(*_arguments(psi=nj.Identity())) is not None
    # A function that is not needlejax's own module-level function.
    assert _executables._key(eqx.filter_jit(lambda x: x), (jnp.ones(2),), {}) is None


def test_an_executable_written_and_read_back_gives_the_same_answer(tmp_path, monkeypatch):
    args = _arguments()
    expected = _endpoint(*args)
    monkeypatch.setattr(_executables, "_DIRECTORY", tmp_path)
    forget_compiled()
    executable, _ = compiled(_endpoint, *args)
    assert len(list(tmp_path.glob("*.executable"))) == 1
    first = executable(*args)
    forget_compiled()
    loads = []
    original = _executables.serialize_executable.deserialize_and_load
    monkeypatch.setattr(
        _executables.serialize_executable, "deserialize_and_load", lambda *a, **k: loads.append(1) or original(*a, **k)
    )
    again, _ = compiled(_endpoint, *args)
    assert loads == [1]  # read from the disk, not traced again
    second = again(*args)
    for result in (first, second):
        assert jax.tree.structure(result) == jax.tree.structure(expected)
        for got, want in zip(jax.tree.leaves(result), jax.tree.leaves(expected), strict=True):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # A file that cannot be read is compiled again, and rewritten.
    (path,) = tmp_path.glob("*.executable")
    path.write_bytes(b"not an executable")
    forget_compiled()
    third, _ = compiled(_endpoint, *args)
    np.testing.assert_array_equal(np.asarray(third(*args).canonical), np.asarray(expected.canonical))
    assert path.stat().st_size > 1000
    forget_compiled()


@pytest.mark.slow
def test_a_second_process_reads_the_first_ones_executables(tmp_path):
    # A fresh process has lowered nothing: LAPACK's kernels (Levenberg–Marquardt's QR) and
    # the executable's own code must come with what it reads.
    cache = tmp_path / "cache"
    scenario = ROOT / "scenarios" / "optimize_aim.toml"
    ours = {"NEEDLEJAX_CACHE_DIR": str(cache), "NEEDLEJAX_EXECUTABLE_CACHE": "1"}
    first = run_subprocess("optimize", scenario, "--json", **ours)
    assert first.returncode == 0, first.stderr
    written = {path: path.stat().st_mtime_ns for path in (cache / "executables").glob("*.executable")}
    assert len(written) == 2  # the solver and the verification
    # PYTHONPROFILEIMPORTTIME: every module the process imports is named on stderr.
    second = run_subprocess("optimize", scenario, "--json", PYTHONPROFILEIMPORTTIME="1", **ours)
    assert second.returncode == 0, second.stderr
    # Reading executables traces nothing, so nothing needs the solvers' libraries (0.45 s).
    imported = {
        line.rsplit("|", 1)[-1].strip() for line in second.stderr.splitlines() if line.startswith("import time")
    }
    assert "equinox" in imported and not {"diffrax", "optimistix", "optax", "lineax"} & imported
    assert {path: path.stat().st_mtime_ns for path in (cache / "executables").glob("*.executable")} == written
    one, two = json.loads(first.stdout), json.loads(second.stdout)
    assert {k: v for k, v in one.items() if k not in TIMES} == {k: v for k, v in two.items() if k not in TIMES}
    assert one["status"] == "found" and one["target_distance"] < 1e-6


@pytest.mark.parametrize("switch", ["NEEDLEJAX_EXECUTABLE_CACHE", "NEEDLEJAX_COMPILATION_CACHE"])
def test_the_command_keeps_executables_beside_jax_s_cache_unless_told_not_to(switch, monkeypatch):
    monkeypatch.setattr(_executables, "_DIRECTORY", None)  # put back afterwards
    monkeypatch.setenv("NEEDLEJAX_CACHE_DIR", str(CACHE))  # the tests' own JAX cache
    monkeypatch.delenv("NEEDLEJAX_EXECUTABLE_CACHE", raising=False)
    cli._configure_jax()
    assert _executables._DIRECTORY == CACHE / "executables"
    monkeypatch.setenv(switch, "0")
    cli._configure_jax()
    assert _executables._DIRECTORY is None
