"""JAX's persistent compilation cache, kept whole across killed runs. JAX writes each entry
with `Path.write_bytes`, which is not atomic, and reads an entry it finds without checking
it: a run killed mid-write leaves a truncated entry, and the next run that compiles the same
program segfaults reading it (no exception to catch). JAX offers no hook, so each command
journals its run: a file `.needlejax-run-PID` holding when it started, removed when it
ends. A journal whose process is gone belongs to a run that was killed: before the next
command turns the cache on, every entry written since that run started is removed (a whole
one is only compiled again), and then the journal.

Entries are judged by when they were written, not by a list of those known whole: other
processes share the folder (a notebook, the test workers), and their entries are not the
command's to delete. Standard library only."""

import os
import time
from pathlib import Path

_JOURNAL = ".needlejax-run-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: alive
        return True
    return True


def open_cache(directory: Path) -> list[str]:
    """Heal the folder after any killed run, then journal this one.

    Args:
        directory: JAX's cache folder (made if missing).

    Returns:
        The names of the entries removed.
    """
    directory.mkdir(parents=True, exist_ok=True)
    removed = []
    for journal in directory.glob(f"{_JOURNAL}*"):
        try:
            pid, started = int(journal.name[len(_JOURNAL) :]), int(journal.read_text() or 0)
        except (OSError, ValueError):
            pid, started = -1, 0  # unreadable: its run was killed as it began
        if pid == os.getpid() or (pid > 0 and _alive(pid)):
            continue
        for path in directory.iterdir():
            if path.is_file() and not path.name.startswith(_JOURNAL):
                try:
                    if path.stat().st_mtime_ns >= started:
                        path.unlink()
                        removed.append(path.name)
                except OSError:
                    pass
        journal.unlink(missing_ok=True)
    own = directory / f"{_JOURNAL}{os.getpid()}"
    # A second of slack: a file system's timestamps may be coarser than the clock's.
    own.write_text(str(time.time_ns() - 1_000_000_000))
    return removed


def close_cache(directory: Path) -> None:
    """End this run's journal: the run was not killed (every write it began has ended).

    Args:
        directory: JAX's cache folder.
    """
    (directory / f"{_JOURNAL}{os.getpid()}").unlink(missing_ok=True)
