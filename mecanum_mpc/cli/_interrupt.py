"""Ctrl-C for the command line: every command ends with status 130 soon after it, nothing half-written.

Two libraries take SIGINT for themselves: OSQP installs its own handler during a solve and keeps the signal
(the solve ends "interrupted" and the run goes on), and CasADi checks for it inside its solvers, where a
KeyboardInterrupt raised in the middle of a call is lost or surfaces as a SystemError. So the command line
takes the signal before either can see it: :func:`handled` blocks SIGINT in the calling (main) thread and in
every thread started after it, and a watcher thread receives it with ``sigtimedwait``. The watcher then asks
the main thread to stop (``_thread.interrupt_main``) every :data:`REDELIVER_EVERY` s until it does; the main
thread's handler raises KeyboardInterrupt where Python code runs, and lets a call into CasADi finish first
(for up to :data:`CASADI_GRACE` s; after that it raises there too, and whatever CasADi makes of that, the next
delivery outside it stops the command). Inside :func:`deferred` (the renames that put a command's outputs in
place) the stop waits for the end of the block. A KeyboardInterrupt can also be lost where Python swallows an
exception (a weakref callback inside importlib, say): until :func:`finish` says the command is reporting its
interrupt, the watcher delivers again once :data:`LOST_AFTER` s have passed since the last raise.

Standard library only: it is installed before numpy, CasADi or OSQP are imported, so that their threads
inherit the blocked signal.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import threading
import time
from types import FrameType
from typing import Iterator

__all__ = ["handled", "deferred", "interrupted", "finish", "REDELIVER_EVERY", "CASADI_GRACE", "LOST_AFTER"]

#: How often the watcher asks the main thread to stop, s.
REDELIVER_EVERY = 0.02
#: How long a call into CasADi may run on after Ctrl-C before the stop is raised inside it, s.
CASADI_GRACE = 0.5
#: How long after a raise without :func:`finish` the stop counts as lost and is delivered again, s.
LOST_AFTER = 0.25


class _State:
    def __init__(self) -> None:
        self.depth = 0
        self.since: float | None = None  # monotonic time of the first Ctrl-C
        self.stopped = False  # a KeyboardInterrupt was raised where Python runs: no more deliveries for a while
        self.raised_at = 0.0  # monotonic time of that raise
        self.finished = False  # the command reports its interrupt (finish): no more deliveries
        self.deferring = 0
        self.quit = threading.Event()
        self.watcher: threading.Thread | None = None


_state = _State()


def interrupted() -> bool:
    """Whether Ctrl-C was pressed during the current command."""
    return _state.since is not None


def _note() -> None:
    if _state.since is None:
        _state.since = time.monotonic()


def _in_casadi(frame: FrameType | None) -> bool:
    module = sys.modules.get("casadi")
    folder = os.path.dirname(getattr(module, "__file__", "") or "") if module is not None else ""
    return bool(folder) and frame is not None and frame.f_code.co_filename.startswith(folder)


def _handler(signum: int, frame: FrameType | None) -> None:
    """The main thread's SIGINT handler: raise, unless a CasADi call (within its grace), a deferred block or the
    handling of an exception runs."""
    _note()
    if _state.deferring or _state.finished or sys.exc_info()[0] is not None:
        return  # an exception is being handled (cleaning up after the stop, say): the next delivery decides
    if _state.stopped and time.monotonic() - _state.raised_at < LOST_AFTER:
        return
    assert _state.since is not None
    inside = _in_casadi(frame)
    if inside and time.monotonic() - _state.since < CASADI_GRACE:
        return
    if not inside:
        _state.stopped, _state.raised_at = True, time.monotonic()
    raise KeyboardInterrupt


def _watch() -> None:
    """Receive SIGINT (blocked everywhere else) and ask the main thread to stop until it has."""
    while not _state.quit.is_set():
        if _state.since is None or _state.finished or (
                _state.stopped and time.monotonic() - _state.raised_at < LOST_AFTER):
            got = signal.sigtimedwait({signal.SIGINT}, 0.1)
            if got is not None:
                _note()
            continue
        signal.sigtimedwait({signal.SIGINT}, 0)  # a second Ctrl-C is the same request
        _thread.interrupt_main(signal.SIGINT)
        _state.quit.wait(REDELIVER_EVERY)


@contextlib.contextmanager
def handled() -> Iterator[None]:
    """Take SIGINT for the duration of a command (re-entrant; main thread only, else it does nothing)."""
    if _state.depth or threading.current_thread() is not threading.main_thread():
        yield
        return
    _state.depth = 1
    _state.since, _state.stopped, _state.deferring, _state.finished = None, False, 0, False
    _state.quit.clear()
    previous = signal.signal(signal.SIGINT, _handler)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    _state.watcher = threading.Thread(target=_watch, name="mecanum-mpc-sigint", daemon=True)
    _state.watcher.start()
    try:
        yield
    finally:
        _state.quit.set()
        _state.watcher.join()
        while signal.sigtimedwait({signal.SIGINT}, 0) is not None:  # drain: nothing arrives after the command
            pass
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        signal.signal(signal.SIGINT, previous)
        _state.depth = 0


def finish() -> None:
    """The command is stopping (its interrupt is being reported): no further KeyboardInterrupt."""
    _state.stopped = _state.finished = True


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A block Ctrl-C does not cut short: a stop requested inside it is raised at its end."""
    _state.deferring += 1
    try:
        yield
    finally:
        _state.deferring -= 1
    if not _state.deferring and _state.since is not None and not _state.stopped:
        _state.stopped, _state.raised_at = True, time.monotonic()
        raise KeyboardInterrupt
