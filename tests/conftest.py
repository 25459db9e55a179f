"""Tests run in float64; the library itself never touches jax_enable_x64.

No XLA flags are set here on purpose: the engine must not hang on a 2-core machine without them.
"""

import jax

jax.config.update("jax_enable_x64", True)
