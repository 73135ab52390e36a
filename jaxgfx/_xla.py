"""Which XLA code generator compiles each renderer's programs on the CPU.

XLA's CPU backend turns a fused group of elementwise operations into machine code with one of two
emitters: its MLIR "fusion emitters" (the default of the jaxlib jaxgfx is tested with) or the older
elemental emitters (``xla_cpu_use_fusion_emitters = false``). For jaxgfx's renderers the older one
compiles in about half the CPU time, and the programs it makes run as fast or faster, except the
path tracer's, which run about half as fast (``docs/benchmarks.md``, "Compile options", measured
by ``python -m tools.compile_cpu``). So the rasterizers and the Whitted tracer compile with the
elemental emitters, the path tracer with XLA's default.

The choice is made per program (``jax.jit(..., compiler_options=...)``), never through
``XLA_FLAGS``, so the user's other programs keep XLA's defaults. It applies only on the CPU. It
steps aside where the user decided: ``xla_cpu_use_fusion_emitters`` named in ``XLA_FLAGS``, or
``JAXGFX_XLA_DEFAULTS=1`` in the environment, keeps XLA's defaults for every renderer.
"""

from __future__ import annotations

import functools
import os

import equinox as eqx

__all__ = ["ENV_DEFAULTS", "compiler_options", "method_jit"]

ENV_DEFAULTS = "JAXGFX_XLA_DEFAULTS"
_FLAG = "xla_cpu_use_fusion_emitters"
_ELEMENTAL = ((_FLAG, False),)
# Per method: the options as a hashable tuple of pairs (``()``: XLA's defaults).
_BY_METHOD = {"raster": _ELEMENTAL, "soft": _ELEMENTAL, "raytrace": _ELEMENTAL, "pathtrace": ()}


def _options(method: str) -> tuple:
    if os.environ.get(ENV_DEFAULTS, "").lower() not in ("", "0", "false", "no", "off"):
        return ()
    if _FLAG in os.environ.get("XLA_FLAGS", ""):
        return ()
    import jax

    if jax.default_backend() != "cpu":
        return ()
    return _BY_METHOD.get(method, ())


def compiler_options(method: str) -> dict | None:
    """The ``compiler_options`` jaxgfx compiles ``method``'s programs with (``None``: XLA's)."""
    return dict(_options(method)) or None


@functools.cache
def _jitted(fun, options: tuple):
    return eqx.filter_jit(fun, compiler_options=dict(options) or None)


def method_jit(method_of):
    """``eqx.filter_jit`` with :func:`compiler_options` of the method ``method_of(*args)`` names.

    One compiled-program cache per method and option set; the wrapper has ``lower`` as a jitted
    function does. Called inside another transformation's trace (a user's ``jit``, or ``grad``),
    it is an ordinary ``filter_jit``: JAX takes compile options only from the outermost program,
    which is the caller's.
    """

    def decorate(fun):
        def pick(args, kwargs):
            import jax

            traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((args, kwargs)))
            return _jitted(fun, () if traced else _options(method_of(*args, **kwargs)))

        @functools.wraps(fun)
        def call(*args, **kwargs):
            return pick(args, kwargs)(*args, **kwargs)

        call.lower = lambda *args, **kwargs: pick(args, kwargs).lower(*args, **kwargs)
        return call

    return decorate
