"""Nothing a killed run leaves behind crashes the next one (#50): the command's own
executables are framed (length and SHA-256) and checked before anything reads them, and
JAX's persistent cache is healed after a run that was killed while it wrote."""

import os
import signal
import subprocess
import sys
import textwrap
import zlib

import jax.numpy as jnp
import numpy as np
import pytest
from command import ROOT

from needlejax._rollout.rollout import _endpoint
from needlejax.runs import _executables, _jax_cache
from needlejax.runs._compiled import compiled, forget_compiled
from needlejax.runs._files import write_atomically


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


@pytest.mark.slow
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
        write_atomically(path, lambda temporary: temporary.write_bytes(b"data"), durable=True)
    assert list(tmp_path.iterdir()) == []  # no file, and no partial one


def _dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def _entry(text: bytes) -> bytes:
    return zlib.compress(text)  # as JAX writes an entry without zstandard


def test_a_killed_run_s_entries_are_removed_and_no_one_else_s(tmp_path):
    old, new = tmp_path / "jit_old-cache", tmp_path / "jit_new-cache"
    old.write_bytes(_entry(b"written before the killed run"))
    os.utime(old, ns=(10**18, 10**18))
    new.write_bytes(_entry(b"whole, but written while the killed run was writing too"))
    (tmp_path / "executables").mkdir()  # the command's own, checked apart
    journals = tmp_path / ".needlejax-runs"
    journals.mkdir()
    dead, alive = _dead_pid(), os.getppid()
    (journals / f"run-{dead}").write_text(str(10**18 + 1))
    (journals / f"run-{alive}").write_text("0")  # a run still going: not judged
    removed = _jax_cache.open_cache(tmp_path)
    assert removed == ["jit_new-cache"] and old.exists() and not new.exists()
    assert sorted(p.name for p in journals.iterdir()) == sorted([f"run-{alive}", f"run-{os.getpid()}"])
    _jax_cache.close_cache(tmp_path)
    assert not (journals / f"run-{os.getpid()}").exists()


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_jax_entry_is_removed_and_a_whole_one_kept(damage, tmp_path):
    whole, hurt = tmp_path / "jit_whole-cache", tmp_path / "jit_hurt-cache"
    entry = _entry(bytes(range(256)) * 64)
    whole.write_bytes(entry)
    hurt.write_bytes(DAMAGES[damage](entry))
    (tmp_path / "jit_hurt-atime").write_bytes(b"12345678")  # JAX's timestamps: not an entry
    assert _jax_cache.open_cache(tmp_path) == ["jit_hurt-cache"]
    assert whole.exists() and (tmp_path / "jit_hurt-atime").exists()
    _jax_cache.close_cache(tmp_path)


def test_each_entry_is_checked_once(tmp_path, monkeypatch):
    (tmp_path / "jit_a-cache").write_bytes(_entry(b"a"))
    _jax_cache.open_cache(tmp_path)
    _jax_cache.close_cache(tmp_path)
    checked = []
    monkeypatch.setattr(_jax_cache, "_decompresses", lambda data: checked.append(data) or True)
    _jax_cache.open_cache(tmp_path)  # the folder as it was: nothing read
    assert checked == []
    (tmp_path / "jit_b-cache").write_bytes(_entry(b"b"))  # a new entry: it alone is read
    _jax_cache.open_cache(tmp_path)
    assert checked == [_entry(b"b")]
    _jax_cache.close_cache(tmp_path)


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
    assert not list((tmp_path / ".needlejax-runs").iterdir())  # that run ended: its journal too


@pytest.mark.slow
def test_a_notebook_s_opt_in_cache_is_healed_filled_and_read_by_the_next_session(tmp_path):
    """`runs.use_compilation_cache` turns JAX's cache on for one process (importing needlejax
    does not), heals the folder first, and leaves no journal when the process exits; a second
    session then reads what the first wrote (JAX's own hit counter)."""
    (tmp_path / "cache" / ".needlejax-runs").mkdir(parents=True)
    (tmp_path / "cache" / ".needlejax-runs" / "run-999999999").write_text("0")  # a killed run's journal
    script = textwrap.dedent(
        """
        import sys
        import jax
        import jax.numpy as jnp
        import needlejax as nj
        from jax._src import monitoring
        from needlejax import runs

        assert not jax.config.jax_compilation_cache_dir  # importing needlejax set nothing
        hits = []
        monitoring.register_event_listener(lambda event, **kw: hits.append(event) if "cache_hits" in event else None)
        folder = runs.use_compilation_cache(sys.argv[1])
        ends = nj.simulate_endpoint(nj.PeriodicStretch(0.2, 2.0), nj.Needle(0.0468, 10.0),
                                    nj.controls([(1, 2.0)]), jnp.array([0.0, 30.0, 0.0]))
        print(folder == __import__("pathlib").Path(sys.argv[1]), int(ends.status), len(hits))
        """
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")} | {"EQX_ON_ERROR": "nan"}
    outputs = []
    for _ in range(2):
        result = subprocess.run(
            [sys.executable, "-c", script, str(tmp_path / "cache")], capture_output=True, text=True, env=env, cwd=ROOT
        )
        assert result.returncode == 0, result.stderr
        outputs.append(result.stdout.split())
    assert outputs[0][:2] == ["True", "0"] and outputs[0][2] == "0"  # nothing to read yet
    assert int(outputs[1][2]) >= 1  # the second session read the first's executables
    assert list((tmp_path / "cache" / ".needlejax-runs").iterdir()) == []  # healed, and closed at exit
    assert any(path.name.endswith("-cache") for path in (tmp_path / "cache").iterdir())
    # With equinox's checks as host callbacks, the adaptive rollouts cannot be cached: it says so.
    checked = subprocess.run(
        [sys.executable, "-c", "from needlejax import runs; runs.use_compilation_cache(__import__('sys').argv[1])",
         str(tmp_path / "cache")], capture_output=True, text=True, env=dict(env, EQX_ON_ERROR="raise"), cwd=ROOT,
    )  # fmt: skip
    assert checked.returncode == 0 and "CallbacksWarning" in checked.stderr and "EQX_ON_ERROR" in checked.stderr
