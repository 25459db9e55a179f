"""JAX's persistent compilation cache for the command line: a second ``jaxlagrange run`` of the same system loads
its compiled programs from disk instead of compiling them again.

The folder is ``$XDG_CACHE_HOME/jaxlagrange`` (``~/.cache/jaxlagrange`` without it); ``--no-compile-cache`` turns it
off. Every program is cached, however quickly it compiled (JAX's default keeps only those over 1 s, and a run's
first call is several programs of under a second each). The command is a program, so it may set JAX's global
configuration; the library never does.
"""

from __future__ import annotations

import os


def cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxlagrange")


def enable_compile_cache(jax) -> None:
    """Point JAX's persistent compilation cache at ``cache_dir()``; a folder that cannot be made leaves it off."""
    path = cache_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
