"""Shared test settings. Tests run on the CPU; float64 tests opt in with `jax.enable_x64`."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
