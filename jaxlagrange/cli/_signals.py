"""Ctrl-C and SIGTERM end the command at once, whatever it is doing: one line, temporary files removed, exit
status 128 + the signal (130 for SIGINT, 143 for SIGTERM).

Raising ``KeyboardInterrupt`` from a handler is not enough. Python runs handlers between bytecodes of the main
thread, so the exception lands wherever that thread is, including in a garbage-collection callback (jax installs
one), where it is printed as "Exception ignored" and swallowed: a Ctrl-C in the first second was lost that way.
And while the main thread is inside a long XLA compilation no handler runs at all. So the handler does not raise:
the C-level handler writes the signal number to a wakeup pipe at once, a watcher thread reads it, removes the
temporary files of writes in progress and ends the process with ``os._exit``.

``main`` sets the handlers before numpy, jax or the library import (the package ``__init__`` is lazy and
``jaxlagrange.cli`` imports only this module first): a Ctrl-C during ``import jax``, about 1 s of every command,
used to be lost. Only the interpreter's own start-up comes before them (tens of milliseconds), where Python's
default handler ends the process with its ``KeyboardInterrupt``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

_EXITS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}
_exiting = threading.Lock()


def _exit_now(signum: int) -> None:
    if not _exiting.acquire(blocking=False):  # the handler and the watcher both see the signal: one exits
        return
    # No import here: the signal may come in the middle of an import (jax's, at the start of every command), where
    # importing the writer could wait on that import or see it half done. A writer never imported has no file open.
    io = sys.modules.get("jaxlagrange._io")
    discard = getattr(io, "discard_partial_writes", None)
    if discard is not None:
        discard()
    with contextlib.suppress(OSError):
        # a new line first on a terminal, where a progress bar may be half drawn
        os.write(2, ("\n" if os.isatty(2) else "").encode() + f"jaxlagrange: {_EXITS[signum]}\n".encode())
    os._exit(128 + signum)


def _watch(fd: int) -> None:
    while True:
        try:
            data = os.read(fd, 64)
        except OSError:
            return
        if not data:  # the write end was closed: the command is over
            return
        for signum in data:
            if signum in _EXITS:
                _exit_now(signum)


@contextlib.contextmanager
def exit_on_signals():
    """While inside, SIGINT and SIGTERM end the process as described above; the previous handlers and wakeup fd
    come back on leaving (``main`` may be called in-process, by tests or a notebook). Outside the main thread,
    where handlers cannot be set, it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    previous = {s: signal.signal(s, lambda signum, frame: _exit_now(signum)) for s in _EXITS}
    old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    watcher = threading.Thread(target=_watch, args=(r,), name="jaxlagrange-signals", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        signal.set_wakeup_fd(old_fd)
        for s, handler in previous.items():
            if handler is not None:  # None: a handler set outside Python, which signal cannot restore
                signal.signal(s, handler)
        os.close(w)
        watcher.join()
        os.close(r)
