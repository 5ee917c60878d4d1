"""Signals of the ``planner`` command: Ctrl-C and SIGTERM end it with one line, never a traceback.

While the command starts (``import planner`` and the imports :func:`planner.cli.main` does
before its work: Pinocchio, yourdfpy, trimesh, scipy; about 1 s, more on a loaded machine),
Python's own SIGINT handler would turn a Ctrl-C into a ``KeyboardInterrupt`` traceback, and
during the import of trimesh (which catches ``BaseException`` around its optional imports)
an exception raised by a signal handler is swallowed: the command would run on. So
:func:`exit_at_once_while_starting` installs, in the ``planner`` process only, handlers
that print ``planner: error: interrupted`` (SIGINT, exit 130) or ``planner: error:
terminated`` (SIGTERM, exit 143) and end the process at once (nothing has been written
yet). :func:`planner.cli.main` calls :func:`restore_defaults` once those imports are done;
from then on a Ctrl-C is a ``KeyboardInterrupt`` (and SIGTERM, in ``main``, an exception of
its own) that unwinds through the ``finally`` blocks (temp files and the live viewer are
cleaned up) and is reported the same way.

``planner/__init__.py`` imports this module first, which calls
:func:`exit_at_once_while_starting`. Nothing here changes the signals of a program that
imports the library: the handlers are installed only when the process runs the ``planner``
command (its script, or ``python -m planner.cli``). Before the interpreter reaches
``planner/__init__.py`` (Python's own start-up and ``site`` imports, 0.1–0.2 s) a Ctrl-C is
Python's to handle.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from types import FrameType

__all__ = ["exit_at_once_while_starting", "restore_defaults", "running_planner_command"]

EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 128 + signal.SIGTERM


def running_planner_command() -> bool:
    """Whether this process runs the ``planner`` command (its console script or ``-m planner.cli``)."""
    script = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if script in ("planner", "planner.exe", "planner-script.py"):
        return True
    words = list(getattr(sys, "orig_argv", ()))
    return any(a == "-m" and b == "planner.cli" for a, b in zip(words, words[1:]))


def _exit_interrupted(signum: int, frame: FrameType | None) -> None:
    """SIGINT while starting: one line on stderr, exit 130 now."""
    try:
        os.write(2, b"planner: error: interrupted\n")
    finally:
        os._exit(EXIT_INTERRUPTED)


def _exit_terminated(signum: int, frame: FrameType | None) -> None:
    """SIGTERM while starting: one line on stderr, exit 143 now."""
    try:
        os.write(2, b"planner: error: terminated\n")
    finally:
        os._exit(EXIT_TERMINATED)


def exit_at_once_while_starting() -> None:
    """In the ``planner`` process: SIGINT and SIGTERM exit at once with one line, until :func:`restore_defaults`."""
    if not running_planner_command() or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _exit_interrupted)
    if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _exit_terminated)


def restore_defaults() -> None:
    """Put Python's SIGINT handler (``KeyboardInterrupt``) and SIGTERM's default back, where ours are installed."""
    if threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGINT) is _exit_interrupted:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if signal.getsignal(signal.SIGTERM) is _exit_terminated:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


exit_at_once_while_starting()  # on import, from planner/__init__.py: before the heavy imports
