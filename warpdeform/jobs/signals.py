"""SIGTERM and SIGHUP handled like SIGINT, so a job stopped by ``timeout``, a farm scheduler or a closed
terminal unwinds like Ctrl-C does: every ``except BaseException`` on the way removes its temporary file.

Python runs a signal handler in the main thread between bytecodes, so the stop is honoured as soon as
the C++ call in progress (a Warp launch, a USD read, one save of a crate output's step, see
:data:`~warpdeform.usd.layers.FLUSH_BYTES`) returns. SIGKILL cannot be caught; the temporary it leaves
is named so that the next run for the same output removes it
(:func:`~warpdeform.usd.layers.stale_temporaries`).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["TERMINATING_SIGNALS", "Interrupted", "exit_status", "terminate_as_interrupt"]

TERMINATING_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
"""Signals that stop a job cleanly (SIGHUP where the platform has it)."""


class Interrupted(KeyboardInterrupt):
    """A job stopped by a signal (a KeyboardInterrupt, so ``except Exception`` never swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_status(interrupt: KeyboardInterrupt) -> int:
    """The shell's convention, 128 + the signal's number: 130 for SIGINT (and a plain
    KeyboardInterrupt), 143 for SIGTERM, 129 for SIGHUP."""
    return 128 + getattr(interrupt, "signum", signal.SIGINT)


@contextmanager
def terminate_as_interrupt():
    """Within the block, SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted`; the handlers in place
    before come back afterwards. A signal already ignored (``nohup`` ignores SIGHUP) stays ignored. After
    the first signal the others are ignored until the block ends, so a second Ctrl-C or SIGTERM cannot
    cut the clean-up short. Outside the main thread (where Python allows no handlers) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def handler(signum, _frame):
        for number in previous:
            signal.signal(number, signal.SIG_IGN)
        raise Interrupted(signum)

    for number in TERMINATING_SIGNALS:
        current = signal.getsignal(number)
        if current is signal.SIG_IGN:
            continue
        previous[number] = current
        signal.signal(number, handler)
    try:
        yield
    finally:
        for number, current in previous.items():
            signal.signal(number, current if current is not None else signal.SIG_DFL)
