"""Nothing a killed run leaves behind crashes the next one (#50): the command's own
executables are framed (length and SHA-256) and checked before anything reads them, and
JAX's persistent cache is healed after a run that was killed while it wrote."""

import os
import signal
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest
from command import ROOT

from needlejax._rollout.rollout import _endpoint
from needlejax.runs import _executables, _jax_cache
from needlejax.runs._compiled import compiled, forget_compiled


def _arguments():
    import needlejax as nj

    psi, needle = nj.PeriodicStretch(0.2, 2.0), nj.Needle(0.0468, 10.0)
    controls = nj.controls([(1, 2.0), (-1, 2.0)])
    entry, t0 = jnp.array([0.0, 30.0, 0.0]), jnp.asarray(0.0)
    return (psi, needle, controls, entry, t0, nj.FixedStep(8), jnp.asarray(1e-9))


DAMAGES = {
    "truncated": lambda data: data[: len(data) // 2],
    "zero-filled": lambda data: bytes(len(data)),
    "a flipped byte": lambda data: data[:-100] + bytes([data[-100] ^ 1]) + data[-99:],
    "an old format": lambda data: data[len(_executables._MAGIC) + 40 :],
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_executable_is_said_deleted_and_compiled_again(damage, tmp_path, monkeypatch, capsys):
    args = _arguments()
    expected = _endpoint(*args)
    monkeypatch.setattr(_executables, "_DIRECTORY", tmp_path)
    forget_compiled()
    compiled(_endpoint, *args)
    (path,) = tmp_path.glob("*.executable")
    whole = path.read_bytes()
    path.write_bytes(DAMAGES[damage](whole))
    forget_compiled()
    loads = []
    monkeypatch.setattr(_executables.serialize_executable, "deserialize_and_load", lambda *a, **k: loads.append(1))
    again, _ = compiled(_endpoint, *args)
    assert loads == []  # refused before XLA saw it
    assert "is damaged (truncated, zeroed or corrupted): compiling it again" in capsys.readouterr().err
    np.testing.assert_array_equal(np.asarray(again(*args).canonical), np.asarray(expected.canonical))
    assert _executables._unframed(path.read_bytes()) is not None  # rewritten whole
    forget_compiled()


def test_an_executable_file_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    path = tmp_path / "a.executable"

    def fail(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError):
        _executables.write_whole(path, b"data")
    assert list(tmp_path.iterdir()) == []  # no file, and no partial one


def _dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def test_a_killed_run_s_entries_are_removed_and_no_one_else_s(tmp_path):
    old, new = tmp_path / "jit_old-cache", tmp_path / "jit_new-cache"
    old.write_bytes(b"written before the killed run")
    os.utime(old, ns=(10**18, 10**18))
    new.write_bytes(b"half writt")
    (tmp_path / "executables").mkdir()  # the command's own, checked apart
    dead, alive = _dead_pid(), os.getppid()
    (tmp_path / f".needlejax-run-{dead}").write_text(str(10**18 + 1))
    (tmp_path / f".needlejax-run-{alive}").write_text("0")  # a run still going: not judged
    removed = _jax_cache.open_cache(tmp_path)
    assert removed == ["jit_new-cache"] and old.exists() and not new.exists()
    assert sorted(p.name for p in tmp_path.glob(".needlejax-run-*")) == sorted(
        [f".needlejax-run-{alive}", f".needlejax-run-{os.getpid()}"]
    )
    _jax_cache.close_cache(tmp_path)
    assert not (tmp_path / f".needlejax-run-{os.getpid()}").exists()


@pytest.mark.slow
def test_a_command_killed_while_it_writes_the_cache_leaves_the_next_one_working(tmp_path):
    """SIGKILL at JAX's write of a cache entry (fault injection: the entry half written, then
    the kill), then the command again on the same cache: it succeeds, and says what it removed."""
    scenario = ROOT / "scenarios" / "periodic_bevel.toml"
    env = {**os.environ, "NEEDLEJAX_CACHE_DIR": str(tmp_path), "NEEDLEJAX_EXECUTABLE_CACHE": "0"}
    killed = textwrap.dedent(f"""
        import os, pathlib, signal, sys
        original = pathlib.Path.write_bytes
        def write_bytes(self, data):
            if str(self).startswith({str(tmp_path)!r}) and self.name.endswith("-cache"):
                original(self, data[: len(data) // 2])
                os.kill(os.getpid(), signal.SIGKILL)
            return original(self, data)
        pathlib.Path.write_bytes = write_bytes
        from needlejax import cli
        sys.exit(cli.main(["simulate", {str(scenario)!r}, "--json"]))
    """)
    first = subprocess.run([sys.executable, "-c", killed], env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == -signal.SIGKILL, first.stderr
    assert any(p.name.endswith("-cache") for p in tmp_path.iterdir())  # the half-written entry
    again = subprocess.run(
        [sys.executable, "-m", "needlejax", "simulate", str(scenario), "--json"],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert "compilation cache entries a killed run may have left half-written" in again.stderr
    assert not list(tmp_path.glob(".needlejax-run-*"))  # that run ended: its journal too
