"""What the command prints, and how: streams that survive a reader that has gone, number formatting, strict JSON.

``jaxlagrange run ... --out f.npz | head -1`` closes stdout after one line (and ``> /dev/full`` fails every write
with ``ENOSPC``). Python ignores SIGPIPE, so the next
write raises ``BrokenPipeError``; letting it propagate would stop the command before it writes ``f.npz``. Here the
stream is pointed at ``/dev/null`` instead (as the Python documentation advises for SIGPIPE) and the command goes
on: its files are written and its exit status is that of the work, not of the reader.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np


class _Survivor:
    """``sys.stdout`` or ``sys.stderr`` (looked up at each write, so pytest's capture works), flushed after every
    write, and sent to ``/dev/null`` once its reader has closed the pipe."""

    def __init__(self, name: str):
        self.name = name

    def _stream(self):
        return getattr(sys, self.name)

    def write(self, text: str) -> int:
        stream = self._stream()
        try:
            stream.write(text)
            stream.flush()
        except BrokenPipeError:
            self._drop(stream)
        except OSError as e:  # a full disk (> /dev/full), a revoked terminal: said once on stderr, the work goes on
            self._drop(stream)
            if self.name == "stdout":
                warn(f"cannot write to stdout ({e.strerror or e}); the files are still written")
        return len(text)

    @staticmethod
    def _drop(stream) -> None:
        """Send the stream's descriptor to ``/dev/null``; what its buffer holds goes there at the next flush."""
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
        try:
            stream.flush()
        except OSError:
            pass

    def flush(self) -> None:
        try:
            self._stream().flush()
        except OSError:
            self.write("")

    def isatty(self) -> bool:
        return self._stream().isatty()

    def fileno(self) -> int:  # tqdm reads the terminal's width through it
        return self._stream().fileno()


STDOUT = _Survivor("stdout")
STDERR = _Survivor("stderr")


def say(*lines: str) -> None:
    """Print each line on stdout."""
    for line in lines:
        print(line, file=STDOUT)


class CLIError(Exception):
    """An error the user can fix: printed as one line, exit status ``status`` (2: bad input; 1: an output that
    could not be written)."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.status = status


def warn(message: str) -> None:
    print(f"jaxlagrange: warning: {message}", file=STDERR)


def error(message: str) -> None:
    """The one line of an error: its message with any line breaks folded."""
    print(f"jaxlagrange: error: {' '.join(str(message).split())}", file=STDERR)


def shown(value) -> str:
    """A parameter value as one would type it after ``--param NAME=``: tuples as ``1,0.5,0.2``."""
    if isinstance(value, (tuple, list)) or (hasattr(value, "shape") and np.ndim(value) >= 1):
        return ",".join(shown(v) for v in np.ravel(np.asarray(value)).tolist())
    if hasattr(value, "shape"):
        value = np.asarray(value).item()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def vector(x) -> str:
    return "[" + ", ".join(f"{float(v):.6g}" for v in np.ravel(x)) + "]"


def indices(idx, limit: int = 10) -> str:
    """``1, 2, 3`` or ``1, 2, ..., 99 (120 in all)``."""
    idx = [int(i) for i in idx]
    if len(idx) <= limit:
        return ", ".join(map(str, idx))
    return ", ".join(map(str, idx[: limit - 1])) + f", ..., {idx[-1]} ({len(idx)} in all)"


def metadata(source, system, args, save_every: int, **extra) -> dict:
    """What a trajectory file records about the run that made it."""
    import jaxlagrange as jl

    return dict(
        system=system.name or source.name,
        source=source.spec,
        params=dict(system.params),
        coords=list(system.coords),
        dt=args.dt,
        steps=args.steps,
        t0=args.t0,
        method=args.method,
        save_every=save_every,
        dtype="float32" if args.float32 else "float64",
        version=jl.__version__,
        **extra,
    )


def write(path: str, save) -> None:
    """Call ``save()``, which writes ``path`` and may return a note, and say so; an ``OSError`` (disk full, ...) is
    one line and exit status 1."""
    try:
        note = save()
    except OSError as e:
        raise CLIError(f"cannot write {path!r}: {e.strerror or e}", status=1) from None
    say(f"wrote {path}" + (f" ({note})" if isinstance(note, str) else ""))


def strict_json(value):
    """``value`` with every non-finite float replaced by ``null``: strict JSON has no ``Infinity`` or ``NaN`` (an
    undetermined parameter's standard error and interval are infinite), and ``fit.json`` must parse anywhere."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
