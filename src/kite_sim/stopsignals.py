"""The signals kite-fly stops a run on, besides SIGINT, and what a hang-up needs.

SIGTERM (a job scheduler's stop) and SIGHUP (the terminal closed) stop a run as Ctrl-C does:
the bag closed, the summary written, exit status 128 + the signal. A SIGHUP that ``nohup``
ignores stays ignored. After a real hang-up every write to the terminal fails (EIO), which
would cost the summary: :func:`detach_from_terminal` points the standard streams that are a
hung-up terminal at ``/dev/null`` first.
"""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import threading

#: stop a run as SIGINT does (SIGHUP: the terminal closed)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Stopped(KeyboardInterrupt):
    """A run stopped by ``signum`` (SIGINT, SIGTERM, SIGHUP): as Ctrl-C, exit status 128 + it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_status(exc: KeyboardInterrupt) -> int:
    """128 + the signal that stopped the run (a plain KeyboardInterrupt: SIGINT, 130)."""
    return 128 + (exc.signum if isinstance(exc, Stopped) else signal.SIGINT)


def wanted(sig: int) -> bool:
    """Whether kite-fly should handle ``sig``: not a SIGHUP that is ignored (``nohup``)."""
    return not (sig == signal.SIGHUP and signal.getsignal(sig) is signal.SIG_IGN)


def detach_from_terminal() -> None:
    """Point stdin/stdout/stderr at /dev/null where they are a hung-up terminal (after SIGHUP):
    a character device other than /dev/null on which ``isatty`` fails (it does once the
    terminal has hung up; a ``kill -HUP`` leaves a live terminal as it is). Files and pipes
    stay as they are."""
    try:
        devnull = os.open(os.devnull, os.O_RDWR)
        null_device = os.fstat(devnull).st_rdev
    except OSError:
        return
    try:
        for fd in (0, 1, 2):
            with contextlib.suppress(OSError):
                st = os.fstat(fd)
                if stat.S_ISCHR(st.st_mode) and st.st_rdev != null_device and not os.isatty(fd):
                    os.dup2(devnull, fd)
    finally:
        os.close(devnull)


def install(on_stop, previous: dict[int, object], signals=STOP_SIGNALS) -> None:
    """Make ``on_stop(signum)`` the handler of each of ``signals`` that is ``wanted``, after
    :func:`detach_from_terminal` for SIGHUP. ``previous`` gets each replaced handler as it goes,
    so a caller that installs inside a ``try`` restores exactly what was installed
    (:func:`restore`), whenever a signal cuts the installing short."""
    def handler(signum, _frame):
        if signum == signal.SIGHUP:
            detach_from_terminal()  # writes to a hung-up terminal fail (EIO)
        on_stop(signum)

    for sig in signals:
        if wanted(sig):
            previous[sig] = signal.signal(sig, handler)


def stop_on_signals(main, argv, before_start: str) -> int:
    """``main(argv)`` of a command line (kite-fly, kite-sweep) with SIGTERM and SIGHUP raising
    :class:`Stopped` as Ctrl-C raises KeyboardInterrupt, so that ``main`` cleans up once for
    all three; their handlers are put back on return. A stop that ``main`` does not catch
    (before its work began: imports, configuration) prints ``before_start`` on stderr, one
    line instead of a traceback, and returns 128 + the signal."""
    import sys

    def stopped(signum: int):
        raise Stopped(signum)

    previous = {}
    try:
        install(stopped, previous)  # inside the try: whatever was installed is put back
        return main(argv)
    except KeyboardInterrupt as exc:
        print(before_start, file=sys.stderr)
        return exit_status(exc)
    finally:
        restore(previous)


def restore(previous: dict[int, object]) -> None:
    """Put back the handlers ``signal.signal`` returned (None, a handler not set from Python:
    the default)."""
    for sig, handler in previous.items():
        signal.signal(sig, signal.SIG_DFL if handler is None else handler)


@contextlib.contextmanager
def ignored(signals=(signal.SIGINT, *STOP_SIGNALS)):
    """Ignore ``signals`` inside the block (a clean-up the user already asked for must finish).
    Outside the main thread (where handlers cannot be set) it does nothing."""
    previous = {}
    try:
        ignore(signals, previous)
        yield
    finally:
        restore(previous)


def ignore(signals=(signal.SIGINT, *STOP_SIGNALS), previous: dict | None = None) -> dict:
    """Ignore ``signals`` from now on (in the main thread; elsewhere nothing); returns the
    handlers they had (into ``previous`` as it goes), for :func:`restore`."""
    previous = {} if previous is None else previous
    if threading.current_thread() is threading.main_thread():
        for sig in signals:
            previous[sig] = signal.signal(sig, signal.SIG_IGN)
    return previous


@contextlib.contextmanager
def deferred(signals=(signal.SIGINT, *STOP_SIGNALS), deliver=lambda: True):
    """Hold ``signals`` back inside the block (a step that must not be cut in half, such as
    starting or stopping worker processes, which would be left running) and deliver the first
    that came once it is over, to the handlers that were in place, if ``deliver()`` (e.g. not
    while an exception is already on its way out: it would replace it). A second signal acts
    at once. Signals that are ignored (SIG_IGN: a background job's SIGINT, ``nohup``'s SIGHUP)
    stay ignored, also for the processes started inside. Outside the main thread it does
    nothing."""
    came: list[int] = []
    previous = {}

    def note(signum, _frame):
        came.append(signum)
        if len(came) > 1:  # asked twice: no more waiting
            restore(previous)
            previous.clear()
            signal.raise_signal(signum)

    try:
        if threading.current_thread() is threading.main_thread():
            for sig in signals:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    previous[sig] = signal.signal(sig, note)
        yield
    finally:
        held = bool(previous)
        restore(previous)
        if held and came and deliver():
            signal.raise_signal(came[0])
