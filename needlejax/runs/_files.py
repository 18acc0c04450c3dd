"""Files written whole or not at all (standard library only): the runners' results, `--out`,
the sweeps' spools and the command's cached executables."""

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


def write_atomically(path: Path, write: Callable[[Path], Any], *, durable: bool = False) -> None:
    """Write a file under a temporary name beside it, then rename: never half a file. A
    process killed on the way leaves at most the temporary file, which nothing reads.

    Args:
        path: the file to write.
        write: `write(temporary_path)` writes the content.
        durable: flush the content to the disk (`fsync`) before the rename, so that a crash
            of the machine cannot leave the name on an empty file (the executable cache's).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(handle)
    try:
        write(Path(temporary))
        if durable:
            with open(temporary, "rb+") as file:
                os.fsync(file.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
