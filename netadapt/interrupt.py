"""Clean stops: SIGINT and SIGTERM become an `Interrupted` exception, never in the middle of a file write.

`netadapt` installs the handler (`handle_signals`) for the length of a command. Outside a `deferred` section a
signal raises `Interrupted` at once, so a fine-tune in progress is abandoned whole: its proposal's result is
written only after it finishes (atomically), and a resumed run redoes it. Inside `deferred` (every atomic write in
netadapt.io) the signal is held until the section ends, so a write is either complete or never started.

`Interrupted` is a KeyboardInterrupt: executors that record a failed proposal and go on (`except Exception`)
let it through, as they let Ctrl-C through.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

__all__ = ["Interrupted", "STOP_SIGNALS", "handle_signals", "deferred", "exit_code"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A stop asked for by a signal; `signum` is the signal's number."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name


def exit_code(err: KeyboardInterrupt) -> int:
    """The shell's convention, 128 + the signal number: 130 for SIGINT (or a plain Ctrl-C), 143 for SIGTERM."""
    return 128 + getattr(err, "signum", signal.SIGINT)


@dataclass
class _State:
    depth: int = 0  # nesting of deferred sections in the main thread
    pending: int | None = None  # a signal that arrived inside one


_state = _State()


def _on_signal(signum: int, frame) -> None:
    if _state.depth > 0:
        _state.pending = signum
        return
    raise Interrupted(signum)


@contextmanager
def handle_signals(signals: tuple[int, ...] = STOP_SIGNALS) -> Iterator[None]:
    """Turn `signals` into `Interrupted` while the block runs (main thread only); the old handlers come back."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _on_signal) for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        _state.pending = None


@contextmanager
def deferred() -> Iterator[None]:
    """Hold a stop signal until the block ends, then raise it; the block itself runs to its end.

    If the block raises, its exception goes on and the held signal stays pending for the next section's end.
    Only the main thread receives signals, so in other threads this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _state.depth += 1
    try:
        yield
    finally:
        _state.depth -= 1
    if _state.depth == 0 and _state.pending is not None:
        signum, _state.pending = _state.pending, None
        raise Interrupted(signum)
