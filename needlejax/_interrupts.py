"""Ctrl-C for the command: a handler that makes an interrupt stick. Standard library only,
so that the command line can use it before JAX is imported."""

import signal
import sys
import threading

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
