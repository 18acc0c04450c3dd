"""Ctrl-C for the command: a handler that makes an interrupt stick. Standard library only,
so that the command line can use it before JAX is imported."""

import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

_INTERRUPTED = threading.Event()
"""Set by `catch_interrupts`' handler: Ctrl-C was pressed."""


def catch_interrupts() -> None:
    """Make Ctrl-C stick (the command calls this; the library installs no handler). Python's
    own handler raises `KeyboardInterrupt` wherever the main thread is, and raised inside a
    garbage-collection callback (JAX registers one) it is printed as "Exception ignored" with
    a traceback, and lost: the run went on to the end. This handler also sets a flag, which
    every `runs` wait (`interruptible`) checks, so a lost exception is raised again there (and its
    "Exception ignored" report is not printed)."""

    def handler(signum, frame):
        _INTERRUPTED.set()
        raise KeyboardInterrupt

    def unraisable(report, default=sys.unraisablehook):
        if not issubclass(report.exc_type, KeyboardInterrupt):  # that one the flag carries
            default(report)

    signal.signal(signal.SIGINT, handler)
    sys.unraisablehook = unraisable


def interrupted() -> bool:
    """Whether Ctrl-C was pressed since `catch_interrupts`.

    Returns:
        The flag.
    """
    return _INTERRUPTED.is_set()


def interruptible(function: Callable, *args, **kwargs) -> Any:
    """`function(*args, **kwargs)` run on a worker thread while this one waits, so that Ctrl-C
    ends the wait at once. A compilation or a computation in XLA holds the calling thread
    until it returns, and Python handles a signal only between bytecodes: a plan of millions
    of samples noticed Ctrl-C seconds late, at its next return to Python. The abandoned work
    goes on in its thread, and the command ends the process without waiting for it
    (`cli.command`).

    Args:
        function: what to run.
        *args: its arguments.
        **kwargs: its keyword arguments.

    Returns:
        What it returns; what it raises is raised here.
    """
    done, outcome = threading.Event(), {}

    def work():
        try:
            outcome["value"] = function(*args, **kwargs)
        except BaseException as error:  # handed to the waiting thread
            outcome["error"] = error
        finally:
            done.set()

    threading.Thread(target=work, daemon=True).start()
    while not done.wait(0.05):
        if interrupted():
            raise KeyboardInterrupt
    if interrupted():
        raise KeyboardInterrupt
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]
