"""Progress meters for long runs: ``simulate(..., progress=...)`` and ``fit(..., progress=...)``.

A compiled ``lax.scan`` cannot report progress from inside without host callbacks, which cost a device sync per
report and break under some transformations. Instead a run with a meter is cut into a few chunks of equal length
(one compiled function, reused), and the meter is told after each chunk. As in diffrax's progress meters, the
meter is an option object that carries the behaviour; the bar itself is drawn by tqdm, a well-kept library.

A meter is an immutable object with ``start(total, description) -> handle``; the handle has ``update(done)`` (the
absolute count done so far), ``close()`` and ``marks``: the ``(done, seconds since start)`` pairs of every update,
from which callers read the compile time (the first chunk) and the speed after it.
"""

from __future__ import annotations

import dataclasses
import sys
import time


class _Handle:
    """What ``start`` returns: records ``(done, seconds)`` at every update and forwards it to a bar, if any."""

    def __init__(self, total: int, bar=None):
        self.total = total
        self.bar = bar
        self.t0 = time.perf_counter()
        self.marks: list[tuple[int, float]] = [(0, 0.0)]

    def update(self, done: int) -> None:
        self.marks.append((int(done), time.perf_counter() - self.t0))
        if self.bar is not None:
            self.bar.update(int(done) - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class AbstractProgressMeter:
    """Base of the progress meters; subclass it for your own (``start`` returns a handle as described above)."""

    chunks: int

    def start(self, total: int, description: str = "") -> _Handle:
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class NoProgressMeter(AbstractProgressMeter):
    """Reports nothing (it still records the timing marks)."""

    chunks: int = 1

    def start(self, total: int, description: str = "") -> _Handle:
        return _Handle(total)


@dataclasses.dataclass(frozen=True)
class TqdmProgressMeter(AbstractProgressMeter):
    """A tqdm bar on ``file`` (default stderr), updated after each of about ``chunks`` chunks of the run.

    More chunks give a smoother bar; each chunk boundary costs one return to Python (a few hundred microseconds),
    so 20 chunks cost nothing measurable on runs long enough to want a bar.
    """

    chunks: int = 20
    file: object = None
    unit: str = "step"

    def start(self, total: int, description: str = "") -> _Handle:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=description or None, unit=self.unit, file=self.file or sys.stderr, leave=True)
        return _Handle(total, bar)


def as_progress_meter(progress) -> AbstractProgressMeter:
    """``progress`` as a meter: ``None``/``False`` → ``NoProgressMeter()``, ``True`` → ``TqdmProgressMeter()``,
    a meter → itself."""
    if progress is None or progress is False:
        return NoProgressMeter()
    if progress is True:
        return TqdmProgressMeter()
    if isinstance(progress, AbstractProgressMeter):
        return progress
    raise ValueError(
        f"progress must be None, a bool or a progress meter (jl.TqdmProgressMeter(), jl.NoProgressMeter()), "
        f"got {progress!r}"
    )
