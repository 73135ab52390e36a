"""Which XLA code generator compiles each renderer's programs on the CPU.

XLA's CPU backend turns a fused group of elementwise operations into machine code with one of two
emitters: its MLIR "fusion emitters" (the default of the jaxlib jaxgfx is tested with) or the older
elemental emitters (``xla_cpu_use_fusion_emitters = false``). For jaxgfx's renderers the older one
compiles in about half the CPU time, and the programs it makes run as fast or faster, except the
path tracer's, which run about half as fast (``docs/benchmarks.md``, "Compile options", measured
by ``python -m tools.compile_cpu``). So the rasterizers and the Whitted tracer compile with the
elemental emitters. The path tracer compiles with XLA's default when its render is large, and with
the elemental emitters when it is small (at most :data:`PATHTRACE_ELEMENTAL_SAMPLES` pixel samples):
there the second or so saved compiling once is more than the render loses (at most about 0.13 s
a render), and compiling is what a first image waits for.

The choice is made per program (``jax.jit(..., compiler_options=...)``), never through
``XLA_FLAGS``, so the user's other programs keep XLA's defaults. It applies only on the CPU. It
steps aside where the user decided: ``xla_cpu_use_fusion_emitters`` named in ``XLA_FLAGS``, or
``JAXGFX_XLA_DEFAULTS=1`` in the environment, keeps XLA's defaults for every renderer.
"""

from __future__ import annotations

import functools
import os

import equinox as eqx

__all__ = ["ENV_DEFAULTS", "PATHTRACE_ELEMENTAL_SAMPLES", "compiler_options", "method_jit"]

ENV_DEFAULTS = "JAXGFX_XLA_DEFAULTS"
_FLAG = "xla_cpu_use_fusion_emitters"
_ELEMENTAL = ((_FLAG, False),)
# Per method: the options as a hashable tuple of pairs (``()``: XLA's defaults).
_BY_METHOD = {"raster": _ELEMENTAL, "soft": _ELEMENTAL, "raytrace": _ELEMENTAL, "pathtrace": ()}
# Pixel samples (width x height x spp) up to which a path-tracer render takes the elemental
# emitters: they compile the program in much less time and run it about half as fast, so up to
# this size the compile time they save exceeds the render time they lose (the figures are in
# docs/benchmarks.md, "Compile options").
PATHTRACE_ELEMENTAL_SAMPLES = 1 << 19


def _options(what) -> tuple:
    """``what``: a method name, or a scene (whose size and samples then count too)."""
    if os.environ.get(ENV_DEFAULTS, "").lower() not in ("", "0", "false", "no", "off"):
        return ()
    if _FLAG in os.environ.get("XLA_FLAGS", ""):
        return ()
    import jax

    if jax.default_backend() != "cpu":
        return ()
    if isinstance(what, str):
        return _BY_METHOD.get(what, ())
    r = what.render
    if r.method == "pathtrace":
        return _ELEMENTAL if r.width * r.height * r.spp <= PATHTRACE_ELEMENTAL_SAMPLES else ()
    return _BY_METHOD.get(r.method, ())


def compiler_options(what) -> dict | None:
    """The ``compiler_options`` jaxgfx compiles programs with (``None``: XLA's).

    ``what`` is a method name (the options of that method's programs of any size) or a
    :class:`~jaxgfx.Scene` (the options of rendering that scene, which for the path tracer depend
    on how many pixel samples it takes).
    """
    return dict(_options(what)) or None


@functools.cache
def _jitted(fun, options: tuple):
    return eqx.filter_jit(fun, compiler_options=dict(options) or None)


def method_jit(method_of):
    """``eqx.filter_jit`` with the :func:`compiler_options` of ``method_of(*args)``: a method name
    or a scene.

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
