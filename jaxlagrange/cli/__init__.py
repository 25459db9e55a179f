"""The ``jaxlagrange`` command: list the catalog, run a system, sweep a parameter, fit parameters to data.

    jaxlagrange list
    jaxlagrange run double_pendulum --plot dp.png --animate dp.gif
    jaxlagrange run my_system.py:make --param g=3.7 --batch 64 --steps 20000 --out run.npz
    jaxlagrange sweep plane_pendulum --param l=0.5,1,2 --steps 5000
    jaxlagrange fit plane_pendulum --data run.npz --fit l --param l=1 --steps 300 --out fit.json --plot fit.png

One module per command (``list``, ``run``, ``sweep``, ``fit``), each with ``register(subparsers, common)`` and
``main(args) -> int``; shared options in ``_options``, systems and data files in ``_load``, printing in
``_output``, signals in ``_signals``. The commands parse, call the library and print: no numerics here.

Exit status: 0 done; 1 an output file could not be written (disk full, ...); 2 bad input (arguments, system files,
data files), always one line on stderr and never a traceback; 3 some trajectories failed (the summary says which
and when; everything computed was still written); 130 interrupted (Ctrl-C); 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import os
from contextlib import nullcontext

# Only the signal module here: a Ctrl-C must end the command from its first moment, so main sets the handlers before
# anything heavy imports (numpy, jax, the library; jaxlagrange/__init__.py is lazy for the same reason).
from ._signals import exit_on_signals


def build_parser() -> argparse.ArgumentParser:
    # The command modules import the library's numerics; main imports them only once its signal handlers are set.
    import jaxlagrange as jl

    from . import fit, run, sweep
    from . import list as list_command
    from ._cache import cache_dir
    from ._options import Parser, system_options

    parser = Parser(prog="jaxlagrange", description="Differentiable Lagrangian mechanics in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxlagrange {jl.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    common = system_options()
    common.add_argument(
        "--no-compile-cache",
        dest="compile_cache",
        action="store_false",
        help=f"do not keep compiled programs in {cache_dir()} (JAX's persistent compilation cache)",
    )
    for command in (list_command, run, sweep, fit):
        command.register(sub, common)
    return parser


def _one_device_per_core(jax) -> None:
    """As a program (not called in-process), ask for one CPU device per core before anything computes, so that
    ``jl.simulate`` and ``jl.sweep`` spread a batch over every core. Too late once a backend exists: keep it."""
    try:
        jax.config.update("jax_num_cpu_devices", max(1, os.cpu_count() or 1))
    except RuntimeError:
        pass


def main(argv: list[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    with exit_on_signals():
        from ._cache import enable_compile_cache, one_cache_warning
        from ._load import user_error
        from ._options import CLIError
        from ._output import STDERR, error

        try:
            args = build_parser().parse_args(argv)
            import jax

            if argv is None:
                _one_device_per_core(jax)
                if getattr(args, "compile_cache", True):
                    enable_compile_cache(jax)

            # The command is a program, not a library call: it computes in float64 unless asked not to. The scoped
            # context manager leaves the global configuration (and an in-process caller's setting) untouched.
            cached = argv is None and getattr(args, "compile_cache", True)
            with jax.enable_x64(not getattr(args, "float32", False)), one_cache_warning() if cached else nullcontext():
                return args.func(args)
        except CLIError as e:
            error(str(e))
            return e.status
        except SystemExit as e:  # --help and --version; or a user's file calling sys.exit
            message = user_error(e)
            if message is None:
                return e.code if isinstance(e.code, int) else 0
            error(message)
            return 2
        except KeyboardInterrupt:  # only where the signal handlers could not be set (not the main thread)
            print("jaxlagrange: interrupted", file=STDERR)
            return 130
        except Exception as e:
            # The library raises ValueError for bad input; anything raised inside a user's system file is the
            # user's too. Any other exception is a bug of jaxlagrange and keeps its traceback.
            message = user_error(e) or (str(e) if isinstance(e, ValueError) else None)
            if message is None:
                raise
            error(message)
            return 2
