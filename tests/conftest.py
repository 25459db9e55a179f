"""Tests run in float64; the library itself never touches jax_enable_x64.

No XLA flags are set here on purpose: the engine must not hang on a 2-core machine without them.

One persistent compilation cache for the whole run, in a fresh temporary folder: the suite compiles the same
program many times (the same system built again in another test, the same CLI run in a subprocess, a notebook
kernel), and XLA's compile is most of the suite's time. The folder is made once, by the first process to load this
file (pytest-xdist's controller, before it starts its workers), and handed down through the environment to the
workers, the CLI subprocesses (``$XDG_CACHE_HOME/jaxlagrange`` is the command's own cache) and the notebook kernels.
The key of an entry is the compiled program itself, so a hit returns what a compile would. It starts empty on
every run, so no run's result depends on an earlier one. ``JL_TEST_COMPILE_CACHE=0`` turns it off.
"""

import atexit
import os
import shutil
import tempfile

if os.environ.get("JL_TEST_COMPILE_CACHE", "1") != "0" and "JL_TEST_CACHE_ROOT" not in os.environ:
    _root = tempfile.mkdtemp(prefix="jl-test-cache-")
    atexit.register(shutil.rmtree, _root, ignore_errors=True)  # the process that made it outlives the workers
    os.environ["JL_TEST_CACHE_ROOT"] = _root
    os.environ["XDG_CACHE_HOME"] = _root
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.join(_root, "jaxlagrange")
    # every program, not only those over JAX's default 1 s: most of the suite's compiles are under a second
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import jax  # noqa: E402  (after the environment above: JAX reads it at import)

jax.config.update("jax_enable_x64", True)
if "JAX_COMPILATION_CACHE_DIR" in os.environ:  # also where a plugin imported JAX before this file
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
