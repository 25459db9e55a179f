"""Tests run in float64; the library itself never touches jax_enable_x64."""

import os

# Remove the XLA:CPU scheduler deadlock on 2-core machines for any LAPACK call a test might make.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
