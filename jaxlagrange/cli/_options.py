"""Options shared by the commands: argparse types that check values (output paths included) at parse time, the
options of the commands that integrate, and the initial state and save stride they imply.

Every output path is checked by its argparse type, so a missing folder or an unknown format is refused before any
work starts: ``--out`` (``.npz``), ``--plot`` (any format matplotlib writes), ``--animate`` (GIF only) and
``fit --out`` (``.json``).
"""

from __future__ import annotations

import argparse
import math
import os
import re

import numpy as np

from ._output import CLIError, warn  # noqa: F401 (CLIError is imported from here by the commands)

DEFAULT_DT = 1e-3
DEFAULT_STEPS = 10_000
MAX_SAVED = 1000  # default save_every keeps at most this many states (plus the initial one)


class Parser(argparse.ArgumentParser):
    # argparse prints usage and calls sys.exit(2); raise instead, so that main(argv) returns the status and prints
    # a single line.
    def error(self, message):
        raise CLIError(f"{message} (see '{self.prog} --help')")


class ParamAction(argparse.Action):
    """``--param NAME=VALUE``, repeatable, into a list; a NAME given twice is refused (it silently kept the last)."""

    def __call__(self, parser, namespace, value, option_string=None):
        items = list(getattr(namespace, self.dest, None) or [])
        name = value.partition("=")[0].strip()
        earlier = [v for v in items if v.partition("=")[0].strip() == name]
        if name and earlier:
            raise argparse.ArgumentError(self, f"{name} is given twice ({earlier[0]!r} and {value!r}): give it once")
        setattr(namespace, self.dest, [*items, value])


def positive_float(text: str) -> float:
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return value


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def nonneg_float(text: str) -> float:
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 and finite, got {text}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return value


def _probe(path: str) -> None:
    """Create (and drop) a file in ``path``'s folder: permissions alone do not tell, e.g. ``/proc`` looks writable
    to root and takes no new files, and finding that out after the run would lose the run."""
    import tempfile

    directory = os.path.dirname(os.path.abspath(path))
    try:
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as e:
        raise ValueError(f"cannot write {path!r}: cannot create files in {directory!r} ({e.strerror or e})") from None


def size_message(message: str) -> str:
    """The library's output-size refusal in command-line terms: the CLI has ``--save-every``, ``--steps`` and
    ``--batch``, not ``max_output_bytes``."""
    message = re.sub(r"save_every=(\d+)", r"--save-every \1", message).replace("save_every", "--save-every")
    return message.replace(", or raise max_output_bytes", ", or run fewer --steps or a smaller --batch")


def output(kind: str):
    """An argparse type for an output file of ``kind`` (``"npz"``, ``"json"``, ``"figure"``, ``"gif"``): the
    folder must exist and be writable, and the extension must name a format that is written."""

    def check(path: str) -> str:
        from .._io import check_writable
        from .._plot import animation_format, figure_format

        try:
            if kind == "figure":
                figure_format(path)
            elif kind == "gif":
                animation_format(path)
            elif os.path.splitext(path)[1].lower() != "." + kind:
                what = {"npz": "the trajectory as .npz", "json": "the fitted parameters as JSON"}[kind]
                raise ValueError(f"{path!r}: this option writes {what}; name the file FILE.{kind}")
            check_writable(path)
            _probe(path)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        return path

    check.__name__ = f"{kind} file"  # argparse names the type in some messages
    return check


def distinct_files(args, *options: str) -> None:
    """Refuse two of ``options`` (``"--plot"``, ``"--animate"``, ...) that name the same file: the second write
    would replace the first with exit status 0, and an output would be lost."""
    seen: dict[str, str] = {}
    for option in options:
        path = getattr(args, option.lstrip("-").replace("-", "_"), None)
        if path is None:
            continue
        key = os.path.normcase(os.path.realpath(path))
        if key in seen:
            raise CLIError(f"{seen[key]} and {option} both name {path!r}: give each output its own file")
        seen[key] = option


def progress_options(p: argparse.ArgumentParser, default: bool | None, on: str, off: str) -> None:
    """``--progress`` / ``--no-progress`` (at most one), into ``args.progress``."""
    bar = p.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=default, help=on)
    bar.add_argument("--no-progress", dest="progress", action="store_false", help=off)


def system_options() -> argparse.ArgumentParser:
    """The options of the commands that integrate a system (run, sweep)."""
    from .._integrators import METHODS

    p = Parser(add_help=False)
    p.add_argument("system", metavar="SYSTEM", help="a catalog name ('jaxlagrange list') or path/to/file.py:factory")
    p.add_argument(
        "--param",
        action=ParamAction,
        metavar="NAME=VALUE",
        help="set a parameter of the system (repeatable, once each)",
    )
    p.add_argument("--q0", nargs="+", metavar="X", help="initial coordinates (n numbers, spaces or commas)")
    p.add_argument("--qdot0", nargs="+", metavar="V", help="initial velocities (n numbers)")
    p.add_argument("--dt", type=positive_float, default=DEFAULT_DT, help=f"time step (default {DEFAULT_DT:g})")
    p.add_argument("--steps", type=positive_int, default=DEFAULT_STEPS, help=f"steps (default {DEFAULT_STEPS})")
    p.add_argument("--t0", type=finite_float, default=0.0, help="initial time (default 0)")
    p.add_argument("--method", choices=sorted(METHODS), default="rk4", help="integrator (default rk4)")
    p.add_argument(
        "--save-every",
        type=positive_int,
        default=None,
        metavar="K",
        help=f"keep every K-th state; must divide --steps (default: at most {MAX_SAVED} saved states, up to "
        f"{20 * MAX_SAVED} where --steps has no divisor that keeps {MAX_SAVED // 10} or more)",
    )
    p.add_argument("--float32", action="store_true", help="compute in float32 (default float64)")
    return p


def numbers(values: list[str] | None, option: str, n: int):
    """``(n,)`` floats from ``--q0 1 2`` or ``--q0 1,2``; ``None`` when the option was not given."""
    if values is None:
        return None
    parts = [v for text in values for v in text.replace(",", " ").split()]
    try:
        out = np.array([float(v) for v in parts])
    except ValueError:
        raise CLIError(f"{option} needs {n} numbers, got {' '.join(values)!r}") from None
    if out.shape != (n,):
        raise CLIError(f"{option} needs {n} numbers (one per coordinate), got {out.size}")
    if not np.all(np.isfinite(out)):
        raise CLIError(f"{option} must be finite, got {' '.join(values)}")
    return out


def initial_state(system, args):
    """``(q0, q̇0)`` from the system's defaults and ``--q0/--qdot0``, ``(n,)`` each."""
    if system.q0 is None and args.q0 is None:
        raise CLIError(f"{system.name or args.system} has no default q0: pass --q0")
    n = int(np.shape(system.q0)[-1]) if system.q0 is not None else len(" ".join(args.q0).replace(",", " ").split())
    q0 = numbers(args.q0, "--q0", n)
    qdot0 = numbers(args.qdot0, "--qdot0", n)
    q0 = np.asarray(system.q0, dtype=float) if q0 is None else q0
    if qdot0 is None:
        qdot0 = np.zeros(n) if system.qdot0 is None else np.asarray(system.qdot0, dtype=float)
    return q0, qdot0


def _divisors(n: int) -> list[int]:
    """The divisors of ``n`` in increasing order, by trial division up to ``√n`` (``n ≤ 2³¹``: at most 46 341
    trials, where the scan upwards for the next divisor took ``n / MAX_SAVED`` of them, forever for a huge n)."""
    small, large, d = [], [], 1
    while d * d <= n:
        if n % d == 0:
            small.append(d)
            if d * d != n:
                large.append(n // d)
        d += 1
    return small + large[::-1]


def save_every(args) -> int:
    """``--save-every``, or the smallest divisor of ``--steps`` that keeps at most ``MAX_SAVED`` states. When that
    keeps fewer than a tenth of them (a prime ``--steps`` keeps 2), the largest divisor that keeps at most twenty
    times as many is taken instead (a prime 10007 keeps all its states), and where there is none either a warning
    says what to pass."""
    from .._checks import MAX_STEPS

    steps = args.steps
    if steps > MAX_STEPS:
        raise CLIError(f"--steps {steps} is more than the {MAX_STEPS} steps one run counts (int32); run fewer steps")
    if args.save_every is not None:
        if steps % args.save_every:
            raise CLIError(f"--save-every {args.save_every} must divide --steps {steps}")
        return args.save_every
    divisors = _divisors(steps)
    k0 = -(-steps // MAX_SAVED)
    k = next(d for d in divisors if d >= k0)
    if k == 1 or steps // k >= MAX_SAVED // 10:
        return k
    below = [d for d in divisors if d < k0 and steps // d <= 20 * MAX_SAVED]
    if below:
        return below[-1]
    warn(
        f"--steps {steps} has no divisor that keeps between {MAX_SAVED // 10} and {20 * MAX_SAVED} states: keeping "
        f"{steps // k + 1} (one every {k} steps); pass --save-every K (a divisor of --steps) or a --steps with small "
        f"factors, e.g. {steps - steps % MAX_SAVED or MAX_SAVED}"
    )
    return k
