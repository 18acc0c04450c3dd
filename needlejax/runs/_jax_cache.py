"""JAX's persistent compilation cache, kept whole across killed runs. JAX writes each entry
with `Path.write_bytes`, which is not atomic, and reads an entry it finds without checking
it: a run killed mid-write leaves a truncated entry, and the next run that compiles the same
program segfaults reading it (no exception to catch). JAX offers no hook, so each command
journals its run: a file `.needlejax-runs/run-PID` holding when it started, removed when it
ends. A journal whose process is gone belongs to a run that was killed: before the next
command turns the cache on, every entry written since that run started is removed (a whole
one is only compiled again), and then the journal.

Any other damage (a full disk, a bad sector, a file cut short by hand) is caught by the
entry's own format: JAX stores each executable compressed (zlib, with its checksum, or
zstd), so an entry that does not decompress is not whole. Each entry is checked once: those
found whole are listed (name, size, modification time) in `needlejax-verified.json`, and
only new or changed entries are decompressed at the next start. Entries are judged by when
they were written and by their format, not deleted for being unknown: other processes share
the folder (a notebook, the test workers), and their whole entries are not the command's to
delete. Standard library only (zstandard when JAX uses it)."""

import atexit
import json
import os
import sys
import time
import warnings
import zlib
from pathlib import Path

from ._files import write_atomically

_JOURNALS = ".needlejax-runs"  # a subfolder: journals come and go without touching the folder's time
_JOURNAL = "run-"
VERIFIED = "needlejax-verified.json"
"""The entries found whole, by name: `[size, modification time in ns]`."""
_ENTRY, _ATIME = "-cache", "-atime"  # JAX's entries and their timestamps (`jax._src.lru_cache`)


def _decompresses(data: bytes) -> bool:
    """Whether `data` is a whole compressed entry, as JAX wrote it (zlib or zstd)."""
    try:
        zlib.decompress(data)
        return True
    except zlib.error:
        pass
    try:
        import zstandard

        zstandard.ZstdDecompressor().decompress(data)
        return True
    except Exception:  # not installed, or not a whole zstd frame either
        return False


def _verify(directory: Path) -> list[str]:
    """Remove the entries that do not decompress; list the others as verified. Nothing to
    do when the folder has not changed since the last check (its modification time, kept in
    a stamp file written in place, which does not change it)."""
    stamp = directory / f"{VERIFIED}.stamp"
    try:
        if int(stamp.read_text()) == directory.stat().st_mtime_ns:
            return []
    except (OSError, ValueError):
        pass
    try:
        known = json.loads((directory / VERIFIED).read_text())
        known = known if isinstance(known, dict) else {}
    except (OSError, ValueError):
        known = {}
    verified, removed = {}, []
    for path in directory.iterdir():
        if not path.name.endswith(_ENTRY) or not path.is_file():
            continue
        try:
            stat = path.stat()
            mark = [stat.st_size, stat.st_mtime_ns]
            if known.get(path.name) == mark or _decompresses(path.read_bytes()):
                verified[path.name] = mark
            else:
                path.unlink()
                removed.append(path.name)
        except OSError:  # gone meanwhile (another process's eviction)
            continue
    write_atomically(directory / VERIFIED, lambda path: path.write_text(json.dumps(verified)))
    with open(stamp, "a+") as file:  # in place: the folder's time stays what was checked
        file.seek(0)
        file.truncate()
        file.write(str(directory.stat().st_mtime_ns))
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: alive
        return True
    return True


def open_cache(directory: Path) -> list[str]:
    """Heal the folder after any killed run, remove the entries that are not whole, then
    journal this run.

    Args:
        directory: JAX's cache folder (made if missing).

    Returns:
        The names of the entries removed.
    """
    directory.mkdir(parents=True, exist_ok=True)
    journals = directory / _JOURNALS
    journals.mkdir(exist_ok=True)
    # Runs whose process is gone were killed: every entry written since the earliest began.
    killed = []
    for journal in journals.glob(f"{_JOURNAL}*"):
        try:
            pid, started = int(journal.name[len(_JOURNAL) :]), int(journal.read_text() or 0)
        except (OSError, ValueError):
            pid, started = -1, 0  # unreadable: its run was killed as it began
        if pid != os.getpid() and not (pid > 0 and _alive(pid)):
            killed.append((journal, started))
    removed = []
    if killed:
        since = min(started for _, started in killed)
        for path in directory.iterdir():
            try:
                if path.is_file() and path.name.endswith((_ENTRY, _ATIME)) and path.stat().st_mtime_ns >= since:
                    path.unlink()
                    removed.append(path.name)
            except OSError:  # gone meanwhile
                pass
        for journal, _ in killed:
            journal.unlink(missing_ok=True)
    removed += _verify(directory)
    own = journals / f"{_JOURNAL}{os.getpid()}"
    # A second of slack: a file system's timestamps may be coarser than the clock's.
    own.write_text(str(time.time_ns() - 1_000_000_000))
    return removed


def close_cache(directory: Path) -> None:
    """End this run's journal: the run was not killed (every write it began has ended).

    Args:
        directory: JAX's cache folder.
    """
    (directory / _JOURNALS / f"{_JOURNAL}{os.getpid()}").unlink(missing_ok=True)


def default_cache_directory() -> Path:
    """The command's folder for JAX's cache: `$NEEDLEJAX_CACHE_DIR`, else
    `$XDG_CACHE_HOME/needlejax/jax` (`~/.cache/needlejax/jax`).

    Returns:
        The folder (perhaps not made yet).
    """
    if os.environ.get("NEEDLEJAX_CACHE_DIR"):
        return Path(os.environ["NEEDLEJAX_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "needlejax" / "jax"


def use_compilation_cache(directory: str | os.PathLike | None = None) -> Path:
    """Turn on JAX's persistent compilation cache for this process, kept whole as the command
    keeps its own: a notebook's one opt-in line. Importing needlejax never does this; after
    it, a new session's first calls load their executables from disk and pay only tracing
    and lowering (`docs/rollouts.md`, "First calls").

    The folder is healed first (`open_cache`: what a killed run left half-written is
    removed, with one line on standard error), this process is journalled until it exits,
    and every compilation is cached, however short (JAX's own default keeps only those
    over a second).

    JAX never caches a program that holds a host callback, and equinox's runtime checks are
    callbacks unless `EQX_ON_ERROR=nan` (or `off`) is set before equinox is imported: among
    them diffrax's checks of its save times, in every `Adaptive` rollout. Without it this
    warns once, and those programs compile in every session (the command sets it; the
    rollouts report their failures as a `Status`, not through those checks).

    Args:
        directory: the cache folder; default the one JAX is already set to, else the
            command's (`$NEEDLEJAX_CACHE_DIR`, else `~/.cache/needlejax/jax`).

    Returns:
        The folder in use.
    """
    import jax

    if directory is None:
        directory = jax.config.jax_compilation_cache_dir or default_cache_directory()
    directory = Path(directory).expanduser()
    removed = open_cache(directory)
    if removed:
        print(
            f"needlejax: removed {len(removed)} compilation cache entries a killed run may have left "
            "half-written (they compile again)",
            file=sys.stderr,
        )
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    atexit.register(close_cache, directory)
    if os.environ.get("EQX_ON_ERROR", "raise") not in ("nan", "off"):
        warnings.warn(
            "JAX does not cache programs with host callbacks, and equinox's runtime checks are callbacks: "
            'set os.environ["EQX_ON_ERROR"] = "nan" before importing needlejax (or equinox) to cache the '
            "Adaptive rollouts too",
            CallbacksWarning,
            stacklevel=2,
        )
    return directory


class CallbacksWarning(UserWarning):
    """`use_compilation_cache` in a process whose equinox checks are host callbacks, which JAX
    never caches."""
