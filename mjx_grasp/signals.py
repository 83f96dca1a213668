"""Stopping on a signal: SIGINT and SIGTERM as exceptions in the main thread, with a record of
them that survives the exception being lost.

Python runs a signal handler between any two bytecodes, also inside a garbage-collector
callback, where an exception it raises is printed and dropped ("Exception ignored in ...") and
the program runs on. So the handler also records the signal, and the places where a command can
stop cleanly (``pending``) look at the record: a stop is never lost, and its dropped exception
is not printed either (``sys.unraisablehook``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from typing import Any

EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143  # 128 + SIGINT, 128 + SIGTERM
_received: list[int] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM as an exception, so a command stops on it as it does on Ctrl-C."""


def _handler(signum: int, frame: Any) -> None:
    _received.append(signum)
    raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


def _quiet_about_recorded_stops(unraisable: Any) -> None:
    """An exception Python had to drop is printed, unless it is a stop the record keeps."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt) and _received:
        return
    sys.__unraisablehook__(unraisable)


def stop_on_signals() -> None:
    """From here on SIGINT raises KeyboardInterrupt and SIGTERM ``Terminated`` (whose default
    ends the process at once, leaving temporary files and worker processes behind)."""
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _handler)
        sys.unraisablehook = _quiet_about_recorded_stops


def pending() -> int | None:
    """The first signal received since ``stop_on_signals`` (None if none): a stop to honour
    even if its exception was lost."""
    return _received[0] if _received else None


def outcome(e: KeyboardInterrupt) -> tuple[str, int]:
    """What a stopped command says it was, and its exit code."""
    if isinstance(e, Terminated) or pending() == signal.SIGTERM:
        return "terminated", EXIT_TERMINATED
    return "interrupted", EXIT_INTERRUPTED


def raise_if_pending() -> None:
    """Raise the stop a lost exception left behind, if any."""
    sig = pending()
    if sig is not None:
        raise Terminated if sig == signal.SIGTERM else KeyboardInterrupt


def exit_process(code: int) -> None:
    """End the process with ``code``. After a stop the interpreter is not torn down
    (``os._exit``, once stdout and stderr are flushed): a compile that XLA's threads are still
    running when the stop arrives can crash the teardown (exit 139 instead of 130 / 143), and
    every file a command writes is whole or gone by the time its main returns. Otherwise the
    command has finished: a stop that arrives while the interpreter is torn down (where Python
    puts the default handlers back, and SIGTERM killed the process, exit -15) is ignored."""
    if code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)
    if threading.current_thread() is threading.main_thread():
        try:
            _ignore_stops()
        except KeyboardInterrupt:  # one that came just before: the command is done all the same
            _ignore_stops()
    sys.exit(code)


def _ignore_stops() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
