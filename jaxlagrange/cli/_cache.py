"""JAX's persistent compilation cache for the command line: a second ``jaxlagrange run`` of the same system loads
its compiled programs from disk instead of compiling them again.

The folder is ``$XDG_CACHE_HOME/jaxlagrange`` (``~/.cache/jaxlagrange`` without it); ``--no-compile-cache`` turns it
off. Every program is cached, however quickly it compiled (JAX's default keeps only those over 1 s, and a run's
first call is several programs of under a second each). The command is a program, so it may set JAX's global
configuration; the library never does. A cache folder that cannot be written, or an entry that is corrupted or was
tampered with, makes JAX warn once per program (24–34 warnings a run, results unaffected): ``one_cache_warning``
turns them into one line.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import warnings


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


@contextlib.contextmanager
def one_cache_warning():
    """Inside: JAX's warnings about the persistent compilation cache (``Error reading/writing persistent compilation
    cache entry ...``) become one line on stderr, the first time; every other warning is shown as before."""
    from ._output import warn

    told, unreadable = [], set()
    with warnings.catch_warnings():
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            text = str(message)
            if "persistent compilation cache" not in text.lower():
                return shown(message, category, filename, lineno, file, line)
            read = re.match(r"Error reading persistent compilation cache entry for '([^']+)'", text)
            if read:
                unreadable.add(read.group(1))
            if not told:
                told.append(text)
                reason = text.rpartition("': ")[2].splitlines()[0][:160]
                warn(
                    f"the compile cache {cache_dir()} could not be used ({reason}); results are not affected "
                    "(unreadable entries are removed, to be rebuilt by the next run; --no-compile-cache turns it off)"
                )
            return None

        warnings.showwarning = show
        try:
            yield
        finally:
            # JAX never replaces an entry it cannot read: without this, every later run would warn again
            for name in unreadable:
                for path in glob.glob(os.path.join(glob.escape(cache_dir()), glob.escape(name) + "-*")):
                    with contextlib.suppress(OSError):
                        os.remove(path)
