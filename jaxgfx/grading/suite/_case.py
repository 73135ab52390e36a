"""What a test case is, before it is written to a reference folder.

A builder (one per exercise module, ``suite/sNN_topic.py``) turns a numpy random generator into
a list of :class:`Case`. The inputs are drawn from the generator; the expected outputs are
computed by the library (``jaxgfx.transforms``, ``jaxgfx.shading``, ...) or, where the library
has no such function yet, by the float64 references of :mod:`jaxgfx.grading._refs`. Nothing is
typed by hand except the answer keys of the conceptual questions (which cite the exam).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["Case", "call", "f32", "i32", "f64", "arr", "unit", "EPS32"]


@dataclasses.dataclass
class Case:
    """One graded test: a function, the calls made to it, and how the outputs are judged.

    ``mode`` says what the worker does with each call: ``call`` (plain), ``jit`` (eager and
    under ``jax.jit``), ``vmap`` (batched and item by item), ``pure`` (twice, watching the
    inputs), ``grad`` (``jax.grad`` of ``sum(f(...) * cotangent)``), ``check_grads``
    (``jax.test_util.check_grads`` in float64) and ``keys`` (one call per PRNG key, vmapped).
    """

    name: str
    function: str
    points: float
    calls: list[dict]
    expected: list | None
    check: dict
    mode: str = "call"
    in_axes: list | None = None
    keys: dict | None = None
    grad: dict | None = None
    forbid: tuple[str, ...] = ()
    description: str = ""
    tags: tuple[str, ...] = ()
    reference: str = ""  # what produced ``expected`` (default: the builder module's REFERENCE)


def call(*args: Any, **kwargs: Any) -> dict:
    """One call's arguments. numpy arrays are traced under jit/vmap; Python values are static."""
    return {"args": list(args), "kwargs": dict(kwargs)}


def f32(x: Any) -> np.ndarray:
    """Inputs are float32, what a student's JAX code computes in by default."""
    return np.asarray(x, np.float32)


def i32(x: Any) -> np.ndarray:
    return np.asarray(x, np.int32)


def unit(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Random unit vectors (n, 3) (or one (3,)), uniform on the sphere."""
    v = rng.normal(size=(n or 1, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v if n else v[0]


def f64(x: Any) -> np.ndarray:
    """The float32 input as the float64 the library reference computes with."""
    return np.asarray(x, np.float64)


def arr(x: Any) -> np.ndarray:
    """A JAX result as a numpy array (float64 when built with x64 on)."""
    return np.asarray(x)


# Float32 machine epsilon: the scale of every tolerance below (the reference is float64, the
# student's code float32, so the error is the float32 rounding of the student's own arithmetic).
EPS32 = float(np.finfo(np.float32).eps)  # 1.19e-7
