"""Measuring a render program: errors against a reference, log-log slopes, and programs compiled
once (compile timed apart) and called with new arrays or keys."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def relative_rmse(img, ref) -> float:
    """``sqrt(mean((img - ref)^2)) / sqrt(mean(ref^2))`` over pixels and channels."""
    img, ref = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    den = np.sqrt(np.mean(ref * ref))
    return float(np.sqrt(np.mean((img - ref) ** 2)) / den) if den > 0 else float("nan")


def loglog_slope(x, y) -> float:
    """Least-squares slope of ``log y`` against ``log x`` (points with x, y > 0)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


@dataclass
class Curve:
    """One error-against-time curve: parameter values, errors, cumulative run times."""

    label: str
    param: str  # what the x values are ("spp", "sigma", "level", ...)
    values: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    times: list = field(default_factory=list)
    compile_s: float = float("nan")

    def add(self, value, error, seconds):
        self.values.append(value)
        self.errors.append(float(error))
        self.times.append(float(seconds))

    @property
    def slope_time(self) -> float:
        return loglog_slope(self.times, self.errors)

    @property
    def slope_param(self) -> float:
        return loglog_slope(self.values, self.errors)


_PROGRAMS: dict = {}  # (structure, leaf shapes and dtypes, options) -> (compiled, compile_s, hlo_ops, equations)
_COMPILER_OPTIONS: dict = {}  # XLA options of every compilation of this run (``--tiny``: optimisation off)


def _compile(lowered):
    return lowered.compile(compiler_options=dict(_COMPILER_OPTIONS)) if _COMPILER_OPTIONS else lowered.compile()


class _Program:
    """A render program compiled once (timed) and called with new arrays or keys.

    Programs are cached by the scene's structure (static fields included) and its leaves'
    shapes and dtypes, so sections that render the same kind of scene share one compilation;
    ``compile_s`` is always the time of that one compilation."""

    def __init__(self, scene):
        from ..leaveout import _count_hlo, render_program

        f, (dynamic, key) = render_program(scene)
        self.dynamic, self.key = dynamic, key
        leaves = jax.tree_util.tree_leaves((dynamic, key))
        cache_key = (jax.tree_util.tree_structure(scene), scene.dtype,
                     tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves),
                     tuple(sorted(_COMPILER_OPTIONS.items())))
        if cache_key not in _PROGRAMS:
            from ..leaveout import count_equations

            traced = jax.jit(f).trace(dynamic, key)  # one trace: equations, HLO and the program
            equations = count_equations(traced.jaxpr)
            lowered = traced.lower()
            hlo = int(sum(_count_hlo(lowered.as_text()).values()))
            t0 = time.perf_counter()
            compiled = _compile(lowered)
            _PROGRAMS[cache_key] = (compiled, time.perf_counter() - t0, hlo, equations)
        self.compiled, self.compile_s, self.hlo_ops, self.equations = _PROGRAMS[cache_key]

    def __call__(self, *, key=None, scene=None) -> tuple[np.ndarray, float]:
        dynamic = self.dynamic if scene is None else eqx.partition(scene, eqx.is_array)[0]
        key = self.key if key is None else key
        t0 = time.perf_counter()
        img = jax.block_until_ready(self.compiled(dynamic, key))
        return np.asarray(img, np.float64), time.perf_counter() - t0

    def warm(self):
        self()
        return self

    def cost(self) -> dict:
        """XLA's cost estimate of the compiled program (``flops``, ``transcendentals``, ...)."""
        ca = self.compiled.cost_analysis()
        if isinstance(ca, (list, tuple)):
            ca = ca[0] if ca else {}
        return dict(ca or {})

    def bound(self) -> Callable:
        """A zero-argument call of the compiled program with this scene's arrays (for timing)."""
        compiled, dynamic, key = self.compiled, self.dynamic, self.key
        return lambda: compiled(dynamic, key)

    def best(self, repeats: int, *, min_seconds: float = 0.5, max_calls: int = 100, **kw):
        """The image and the best (minimum) of at least ``repeats`` timed calls, repeated until
        ``min_seconds`` have passed (at most ``max_calls``): on a shared machine the minimum of
        many calls is the time the program needs, the other calls measure the neighbours."""
        out, best, spent, calls = None, np.inf, 0.0, 0
        while calls < repeats or (spent < min_seconds and calls < max_calls):
            out, t = self(**kw)
            best, spent, calls = min(best, t), spent + t, calls + 1
        return out, best


def _batched_mean(program: _Program, key, n_batches: int, checkpoints, on_checkpoint):
    """Average ``n_batches`` independent renders (keys ``fold_in(key, i)``); at every batch
    count in ``checkpoints`` call ``on_checkpoint(mean_image, batches, seconds)``."""
    acc, seconds = None, 0.0
    for i in range(1, n_batches + 1):
        img, dt = program(key=jax.random.fold_in(key, i))
        seconds += dt
        acc = img if acc is None else acc + img
        if i in checkpoints:
            on_checkpoint(acc / i, i, seconds)
    return acc / n_batches, seconds

