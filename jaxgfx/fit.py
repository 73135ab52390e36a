"""Inverse shading: recover what made an image by optimising through the renderer.

``fit(scene, target, params)`` changes the scene leaves named by key paths
(``"materials.ball.diffuse"``, ``"lights[0].position"``, ``"camera.fov_y"``, ...) until the rendered
image matches ``target``. It is nonlinear least squares on the image residual
``r = sqrt(mask) * psi(render(scene(theta)) - target)``:

* ``solver="lm"`` (default): Levenberg-Marquardt (Levenberg 1944, Marquardt 1963),
  ``optimistix.LevenbergMarquardt``;
* ``solver="gauss_newton"``: ``optimistix.GaussNewton`` (no damping: fast near the answer, may
  diverge from a poor start);
* ``solver="bfgs"``: ``optimistix.BFGS`` on the scalar loss ``0.5 |r|^2`` (gradient only);
* ``solver="adam"``: Adam (Kingma and Ba 2015) with an exponentially decaying learning rate, the
  optimiser of the Mitsuba 3 inverse-rendering tutorials, for comparison.

The solver is driven one step at a time from Python (``solver.init`` / ``solver.step`` /
``solver.terminate``, each step one jitted call) so that the loss of every step is recorded and a
NaN stops the fit at the step where it appears. Monte Carlo renderers (``pathtrace``) use the same
key in every step (common random numbers), so the objective is a deterministic function.

**Constraints by reparameterisation.** The solver works on unconstrained numbers ``z``; each
parameter is mapped to its domain:

=====================================================  ===========================  ===========
parameter                                              domain                       map
=====================================================  ===========================  ===========
material ``ambient, diffuse, specular, mirror,``       ``(0, 1)`` per channel       sigmoid
``transmission``
material ``shininess``, ``ior``; light ``color``;      ``(0, inf)``                 exp
``emission``; ``environment.radiance``;
``render.background``, ``sigma``, ``gamma``;
sphere ``radius``, plane ``size``; camera ``near/far``
``camera.fov_y``                                       ``(0, 180)`` degrees         scaled sigmoid
directional light ``direction``, plane ``normal``      unit vectors                 tangent offsets
positions, ``camera.target/up``, mesh ``vertices``     free                         identity
``objects[i].pose`` (virtual: a mesh's rigid motion)   rotation vector, translation identity
``bounds={path: (lo, hi)}``                            ``(lo, hi)``, ``(lo, inf)``  sigmoid / exp
=====================================================  ===========================  ===========

So shininess is fitted as ``log f``, which is what makes a stiff exponent (``f`` from 1 to 200)
well scaled. A starting value on the boundary of its domain (a colour of exactly 0 or 1) is moved
inside by ``1e-3`` so that its ``z`` is finite.

**Scaling.** Before the first step a probe computes the Jacobian ``J = dr/dz`` at the start
(forward mode, one column per number fitted; or, with ``jac="bwd"``, the column norms estimated
from ``J^T w`` for a few random ``w``) and LM, Gauss-Newton and
BFGS work on ``u = |J_j| z_j``, so that every column has unit norm (the diagonal scaling of
Marquardt 1963 / More 1978). The same probe refuses parameters with no effect on the image: a
column that is exactly zero raises ``ValueError`` before any iteration (Adam, which has no probe,
checks its first gradient the same way).

**Robust losses.** ``loss="huber"`` or ``"cauchy"`` with ``loss_scale = c`` replaces each residual
by ``sign(r) sqrt(2 rho(r))`` so that ``0.5 |r~|^2 = sum rho(r)`` (iteratively reweighted least
squares in one expression; Triggs et al. 2000, "Bundle adjustment - a modern synthesis", 4.3).
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from . import _cache
from .scene._paths import get_path, parse_path
from .scene._types import Mesh, Scene

__all__ = [
    "fit",
    "FitResult",
    "FitError",
    "FitProblem",
    "fit_problem",
    "SOLVERS",
    "LOSSES",
    "STOPPED",
    "srgb_to_linear",
    "linear_to_srgb",
    "rotation_matrix",
    "posed_vertices",
    "silhouette",
]

SOLVERS = ("lm", "gauss_newton", "bfgs", "adam")
LOSSES = ("l2", "huber", "cauchy")
# Why a fit stopped (``FitResult.stopped``).
STOPPED = ("converged", "max_steps", "nonfinite", "failed", "interrupted")

_UNIT_TERMS = ("ambient", "diffuse", "specular", "mirror", "transmission")
_BOUNDARY_NUDGE = 1e-3  # how far a start on the edge of (0, 1) or (0, inf) is moved inside


# --------------------------------------------------------------------------------------------
# Parameters: key path, shape, and the map from unconstrained z to the parameter's domain.


@dataclasses.dataclass(frozen=True)
class _Param:
    """One fitted leaf (static: hashable, part of the compiled program's key)."""

    path: str
    shape: tuple[int, ...]
    kind: str  # "free" | "unit" | "positive" | "interval" | "lower" | "upper" | "direction" | "pose"
    lo: tuple[float, ...] | None = None
    hi: tuple[float, ...] | None = None
    offset: int = 0  # where this parameter's z starts in the flat z vector

    @property
    def size(self) -> int:
        """Number of unconstrained numbers (a direction has 2 tangent offsets for 3 components)."""
        return 2 if self.kind == "direction" else int(np.prod(self.shape, dtype=np.int64))

    def labels(self) -> list[str]:
        if self.kind == "direction":
            return [f"{self.path}(tangent 1)", f"{self.path}(tangent 2)"]
        if self.shape == ():
            return [self.path]
        return [f"{self.path}[{', '.join(map(str, idx))}]" for idx in np.ndindex(*self.shape)]

    def _bounds(self, dtype):
        lo = None if self.lo is None else jnp.asarray(np.reshape(self.lo, self.shape), dtype)
        hi = None if self.hi is None else jnp.asarray(np.reshape(self.hi, self.shape), dtype)
        return lo, hi

    def to_value(self, z: Float[Array, " n"], start: Array | None = None) -> Array:
        """Unconstrained ``z`` (flat) -> the leaf value. A direction is
        ``normalize(d0 + z_1 t_1 + z_2 t_2)`` in a tangent frame of its start ``d0`` (smooth for
        every direction within 90 degrees of the start, no pole to fall into); ``z = 0`` is the start."""
        dtype = z.dtype
        if self.kind == "direction":
            d0 = start / jnp.linalg.norm(start)
            # helper axis: the coordinate axis least aligned with d0 (never parallel to it)
            helper = jnp.eye(3, dtype=dtype)[jnp.argmin(jnp.abs(d0))]
            t1 = jnp.cross(d0, helper)
            t1 = t1 / jnp.linalg.norm(t1)
            t2 = jnp.cross(d0, t1)
            v = d0 + z[0] * t1 + z[1] * t2  # |v| >= 1: the normalisation is safe
            return v / jnp.linalg.norm(v)
        z = z.reshape(self.shape)
        lo, hi = self._bounds(dtype)
        if self.kind in ("free", "pose"):
            return z
        if self.kind == "unit":
            return jax.nn.sigmoid(z)
        if self.kind == "positive":
            return jnp.exp(z)
        if self.kind == "interval":
            return lo + (hi - lo) * jax.nn.sigmoid(z)
        if self.kind == "lower":
            return lo + jnp.exp(z)
        if self.kind == "upper":
            return hi - jnp.exp(z)
        raise AssertionError(self.kind)  # pragma: no cover - kinds are fixed in _make_param

    def to_z(self, value: np.ndarray) -> np.ndarray:
        """The leaf value -> unconstrained ``z`` (float64 numpy, flat), nudged inside the domain."""
        x = np.asarray(value, np.float64).reshape(self.shape)
        nudge = _BOUNDARY_NUDGE
        lo = None if self.lo is None else np.reshape(self.lo, self.shape).astype(np.float64)
        hi = None if self.hi is None else np.reshape(self.hi, self.shape).astype(np.float64)
        if self.kind == "direction":
            return np.zeros(2)  # the start itself (the problem's scene holds it as d0)
        if self.kind in ("free", "pose"):
            z = x
        elif self.kind == "unit":
            p = np.clip(x, nudge, 1 - nudge)
            z = np.log(p) - np.log1p(-p)
        elif self.kind == "positive":
            z = np.log(np.maximum(x, nudge))
        elif self.kind == "interval":
            width = hi - lo
            p = np.clip((x - lo) / width, nudge, 1 - nudge)
            z = np.log(p) - np.log1p(-p)
        elif self.kind == "lower":
            z = np.log(np.maximum(x - lo, nudge * np.maximum(1.0, np.abs(lo))))
        else:  # upper
            z = np.log(np.maximum(hi - x, nudge * np.maximum(1.0, np.abs(hi))))
        return z.reshape(-1)


def _default_kind(scene: Scene, tokens: list) -> str:
    """The reparameterisation for a leaf when no bounds are given (see the module docstring)."""
    head, field = tokens[0], tokens[-1]
    if head == "materials":
        if field in _UNIT_TERMS:
            return "unit"
        if field in ("emission", "shininess", "ior"):
            return "positive"
        return "free"
    if head == "lights":
        if field == "color":
            return "positive"
        if field == "direction":
            return "direction"
        return "free"
    if head == "camera":
        if field == "fov_y":
            return "fov"
        if field in ("near", "far"):
            return "positive"
        return "free"
    if head == "environment":
        return "positive"
    if head == "render":
        return "positive"  # background, sigma, gamma, shadow_bias
    if head == "objects":
        if field in ("radius", "size"):
            return "positive"
        if field == "normal":
            return "direction"
        return "free"
    return "free"


_POSE = re.compile(r"objects\[(\d+)\]\.pose")


def _pose_param(scene: Scene, path: str, bounds) -> _Param:
    i = int(_POSE.fullmatch(path).group(1))
    if i >= len(scene.objects):
        raise ValueError(f"params: {path!r}: index [{i}] out of range (there are {len(scene.objects)} objects)")
    if not isinstance(scene.objects[i], Mesh):
        raise ValueError(f"params: {path!r}: a pose moves a mesh's vertices rigidly, but objects[{i}] is a "
                         f"{type(scene.objects[i]).__name__}; fit its center (or point/normal) instead")
    if scene.render.method in ("raytrace", "pathtrace") and scene.accel is not None:
        raise ValueError(f"params: {path!r}: the {scene.render.method} method traces meshes through a BVH "
                         "built once at load, so a mesh cannot move during a fit; use method 'soft' "
                         "(or 'raster')")
    if bounds is not None:
        raise ValueError(f"bounds[{path!r}]: a pose (rotation vector, translation) takes no bounds")
    return _Param(path, (6,), "pose")


def _make_param(scene: Scene, path: str, bounds) -> _Param:
    if isinstance(path, str) and _POSE.fullmatch(path):
        return _pose_param(scene, path, bounds)
    tokens = parse_path(path)
    leaf = get_path(scene, path)  # ValueError naming the path when it does not exist
    if not jnp.issubdtype(leaf.dtype, jnp.floating):
        raise ValueError(f"params: {path!r} is an integer leaf ({leaf.dtype}); only float leaves "
                         "(colours, positions, exponents, ...) can be fitted")
    shape = tuple(leaf.shape)
    if tokens[0] == "objects" and tokens[-1] == "tangent":
        raise ValueError(f"params: {path!r}: a plane's tangent must stay orthogonal to its normal "
                         "and cannot be fitted on its own; fit 'normal' (and the square turns with it)")
    if tokens[0] == "objects" and isinstance(scene.objects[tokens[1]], Mesh) and \
            scene.render.method in ("raytrace", "pathtrace") and scene.accel is not None:
        raise ValueError(f"params: {path!r}: the {scene.render.method} method traces meshes through "
                         "a BVH built once at load, so their vertices cannot move during a fit; "
                         "use method 'soft' (or 'raster') for geometry")
    if bounds is not None:
        lo, hi = bounds
        lo_t = None if lo is None else tuple(np.broadcast_to(np.asarray(lo, np.float64), shape).reshape(-1).tolist())
        hi_t = None if hi is None else tuple(np.broadcast_to(np.asarray(hi, np.float64), shape).reshape(-1).tolist())
        if lo_t is not None and hi_t is not None:
            if not all(a < b for a, b in zip(lo_t, hi_t, strict=True)):
                raise ValueError(f"bounds[{path!r}]: need lo < hi, got {bounds}")
            return _Param(path, shape, "interval", lo_t, hi_t)
        if lo_t is not None:
            return _Param(path, shape, "lower", lo_t, None)
        if hi_t is not None:
            return _Param(path, shape, "upper", None, hi_t)
        return _Param(path, shape, "free")
    kind = _default_kind(scene, tokens)
    if kind == "direction" and shape != (3,):
        kind = "free"
    if kind == "fov":  # a scalar in degrees
        return _Param(path, shape, "interval", (0.0,) * max(1, math.prod(shape)), (180.0,) * max(1, math.prod(shape)))
    return _Param(path, shape, kind)


def _check_start(param: _Param, value: np.ndarray) -> None:
    x = np.asarray(value, np.float64)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"params: the start of {param.path!r} is not finite ({x.tolist()}); give a "
                         "finite starting guess")
    if param.kind == "direction" and np.linalg.norm(x) == 0:
        raise ValueError(f"params: the start of {param.path!r} is the zero vector; give a direction")
    lo = None if param.lo is None else np.reshape(param.lo, param.shape)
    hi = None if param.hi is None else np.reshape(param.hi, param.shape)
    if lo is not None and np.any(x < lo) or hi is not None and np.any(x > hi):
        raise ValueError(f"params: the start of {param.path!r} ({x.tolist()}) is outside its bounds "
                         f"({param.lo}, {param.hi}); start inside them or widen the bounds")


# --------------------------------------------------------------------------------------------
# The problem: parameters -> image -> residual, as a pytree so one compiled step serves every fit
# with the same structure (the scene's arrays, the target and the scaling are arguments).


class FitProblem(eqx.Module):
    """The residual function of a fit. ``z`` is the flat vector of unconstrained parameters.

    Attributes:
      scene: the scene with the starting values.
      target: the image to match, ``(H, W, 3)`` linear radiance (``(H, W, 1)`` coverage for
        ``output="silhouette"``).
      weights: per-value weights of the target's shape (the mask), or ``None``.
      key: the PRNG key used by every render of the fit (common random numbers).
      scale: per-component scaling, ``u = scale * z`` is what the solver sees.
    """

    scene: Scene
    target: Float[Array, "H W 3"]
    weights: Float[Array, "H W 3"] | None
    key: PRNGKeyArray
    scale: Float[Array, " n"]
    params: tuple = eqx.field(static=True)
    loss: str = eqx.field(static=True, default="l2")
    loss_scale: float = eqx.field(static=True, default=0.1)
    output: str = eqx.field(static=True, default="rgb")  # "rgb" | "silhouette"
    # How the solver differentiates: "fwd" renders ``soft`` with its forward-mode sums (the
    # default custom VJP has no JVP), "bwd" with the reverse-mode ones.
    jac: str = eqx.field(static=True, default="bwd")

    @property
    def size(self) -> int:
        return sum(p.size for p in self.params)

    def _value(self, p: _Param, z: Float[Array, " n"]) -> Array:
        start = self.scene.get(p.path) if p.kind == "direction" else None
        return p.to_value(z[p.offset : p.offset + p.size], start)

    def values(self, z: Float[Array, " n"]) -> dict[str, Array]:
        return {p.path: self._value(p, z) for p in self.params}

    def scene_at(self, z: Float[Array, " n"]) -> Scene:
        s = self.scene
        for p in self.params:
            v = self._value(p, z)
            if p.kind == "pose":
                i = int(_POSE.fullmatch(p.path).group(1))
                s = s.with_value(f"objects[{i}].vertices", posed_vertices(self.scene.objects[i].vertices, v))
            else:
                s = s.with_value(p.path, v)
        return s

    def image(self, z: Float[Array, " n"]) -> Float[Array, "H W C"]:
        s = self.scene_at(z)
        mode = "forward" if self.jac == "fwd" else "reverse"
        if self.output == "silhouette":
            return silhouette(s, mode=mode)[..., None].astype(z.dtype)
        if s.render.method == "soft":
            from .soft import render_soft

            return render_soft(s, self.key, mode=mode).astype(z.dtype)
        from .render import render_fn

        return render_fn(s.render.method)(s, self.key).astype(z.dtype)

    def residual_z(self, z: Float[Array, " n"]) -> Float[Array, " N"]:
        """The (robust, weighted) residual, flat, in image units."""
        r = self.image(z) - self.target.astype(z.dtype)
        r = _robust(r, self.loss, self.loss_scale)
        if self.weights is not None:
            r = r * jnp.sqrt(self.weights.astype(z.dtype))
        return r.reshape(-1)

    def residual(self, u: Float[Array, " n"]) -> Float[Array, " N"]:
        """The residual as the solver sees it, in scaled coordinates ``u = scale * z``."""
        return self.residual_z(u / self.scale)

    def mean_loss(self, residual: Float[Array, " N"]) -> Array:
        """The reported loss: the weighted mean of ``r~^2`` (for ``"l2"`` the mean squared error)."""
        n = self.target.size if self.weights is None else jnp.sum(self.weights)
        return jnp.sum(residual**2) / n


def silhouette(scene: Scene, *, mode: str = "reverse") -> Float[Array, "H W"]:
    """The SoftRas coverage ``1 - prod_j (1 - D_j)`` of all the scene's triangles (spheres and
    planes tessellated as ``raster`` does) with ``render.sigma``: the image a silhouette fit
    compares (``fit(..., output="silhouette")``). ``mode``: as :func:`jaxgfx.soft.soft_silhouette`
    (``"forward"`` for ``jax.jvp``/``jax.jacfwd``, ``"reverse"`` for ``jax.grad``)."""
    from .raster import vertex_stage, view_projection
    from .soft import soft_silhouette
    from .tessellate import scene_triangles

    positions, _, faces, _ = scene_triangles(scene)
    clip = vertex_stage(positions, view_projection(scene))
    r = scene.render
    return soft_silhouette(clip, faces, height=r.height, width=r.width, sigma=r.sigma, mode=mode)


def rotation_matrix(omega: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """Rotation by the rotation vector ``omega`` (axis times angle in radians; Rodrigues 1840):
    ``R = I + a K + b K^2`` with ``K = [omega]x``, ``a = sin t / t``, ``b = (1 - cos t) / t^2``.

    Near ``t = 0`` both ratios are 0/0; a double where feeds them ``t = 1`` there and takes the
    Taylor series ``a = 1 - t^2/6``, ``b = 1/2 - t^2/24`` instead, so value and gradient are
    finite at the identity (where a pose fit usually starts)."""
    t2 = jnp.sum(omega * omega)
    small = t2 < 1e-6
    t = jnp.sqrt(jnp.where(small, 1.0, t2))
    a = jnp.where(small, 1 - t2 / 6, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24, (1 - jnp.cos(t)) / jnp.where(small, 1.0, t2))
    x, y, zc = omega[0], omega[1], omega[2]
    zero = jnp.zeros_like(x)
    K = jnp.stack([jnp.stack([zero, -zc, y]), jnp.stack([zc, zero, -x]), jnp.stack([-y, x, zero])])
    return jnp.eye(3, dtype=omega.dtype) + a * K + b * (K @ K)


def posed_vertices(vertices: Float[Array, "V 3"], pose: Float[Array, "6"]) -> Float[Array, "V 3"]:
    """``R(pose[:3]) (v - c) + c + pose[3:]``: a rigid motion about the vertices' centroid ``c``
    (world space), so rotation and translation are not coupled through a far-away origin."""
    c = jnp.mean(vertices, axis=0)
    R = rotation_matrix(pose[:3])
    return (vertices - c) @ R.T + c + pose[3:]


def _robust(r: Array, loss: str, c: float) -> Array:
    """``sign(r) sqrt(2 rho(r))``: residuals whose squares sum to ``2 sum rho``."""
    if loss == "l2":
        return r
    a = jnp.abs(r)
    if loss == "huber":
        # rho = r^2/2 for |r| <= c, c (|r| - c/2) beyond: sqrt(2 rho) = sqrt(2 c |r| - c^2) >= c
        # there. Double where: the sqrt branch is fed c where it is not selected, so its
        # derivative c / sqrt(.) stays finite at r = 0.
        outer = a > c
        lin = jnp.sqrt(jnp.where(outer, 2 * c * a - c * c, c * c))
        return jnp.where(outer, jnp.sign(r) * lin, r)
    if loss == "cauchy":
        # rho = c^2/2 log(1 + (r/c)^2): sqrt(2 rho) = |r| sqrt(log1p(x^2) / x^2), x = r/c, and the
        # ratio tends to 1 at x = 0 (0/0 there: double where, feeding x = 1 to the ratio).
        x2 = (r / c) ** 2
        small = x2 < 1e-12
        ratio = jnp.log1p(jnp.where(small, 1.0, x2)) / jnp.where(small, 1.0, x2)
        return r * jnp.sqrt(jnp.where(small, 1.0 - x2 / 2, ratio))
    raise AssertionError(loss)  # pragma: no cover - checked in fit


def _as_key(key, scene: Scene):
    if key is None:
        return jax.random.key(scene.render.seed)
    if isinstance(key, int):
        return jax.random.key(key)
    return key


def fit_problem(
    scene: Scene,
    target: Float[ArrayLike, "H W 3"],
    params: Sequence[str] | Mapping[str, ArrayLike],
    *,
    loss: str = "l2",
    loss_scale: float = 0.1,
    mask: ArrayLike | None = None,
    key: PRNGKeyArray | int | None = None,
    bounds: Mapping[str, tuple] | None = None,
    output: str = "rgb",
    jac: str = "fwd",
) -> tuple[FitProblem, Float[Array, " n"]]:
    """Check the inputs and build the residual function; returns ``(problem, z0)`` (scale 1).

    This is what :func:`fit` optimises; it is public so that the gradients the solver uses can be
    checked (``jax.jacfwd(problem.residual_z)(z0)``) and so that other optimisers can be tried.
    ``jac``: the mode the residual will be differentiated in, ``"fwd"`` (``jax.jvp``,
    ``jax.jacfwd``) or ``"bwd"`` (``jax.grad``, ``jax.vjp``); only ``soft`` renders differently.
    """
    if jac not in ("fwd", "bwd"):
        raise ValueError(f"jac: expected 'fwd' or 'bwd', got {jac!r}")
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene from jaxgfx.load_scene, got {type(scene).__name__}")
    from .render import render_fn

    render_fn(scene.render.method)  # ValueError on an unknown method, before tracing
    if isinstance(params, str):
        params = [params]
    if isinstance(params, Mapping):
        starts = dict(params)
        paths = list(params)
    else:
        paths = list(params)
        starts = {}
    if not paths:
        raise ValueError("params: name at least one key path to fit, e.g. ['materials.ball.diffuse']")
    if len(set(paths)) != len(paths):
        dup = sorted({p for p in paths if paths.count(p) > 1})
        raise ValueError(f"params: {', '.join(map(repr, dup))} named more than once; name each once")
    for p in paths:
        m = _POSE.fullmatch(p) if isinstance(p, str) else None
        if m and f"objects[{m.group(1)}].vertices" in paths:
            raise ValueError(f"params: {p!r} and 'objects[{m.group(1)}].vertices' both move the same mesh; "
                             "fit one of them")
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - set(paths))
    if unknown:
        raise ValueError(f"bounds: {', '.join(map(repr, unknown))} not in params; bound only fitted paths")
    if loss not in LOSSES:
        raise ValueError(f"loss: expected one of {', '.join(LOSSES)}, got {loss!r}")
    if not (loss_scale > 0 and math.isfinite(loss_scale)):
        raise ValueError(f"loss_scale: expected a positive number (the residual where the robust loss "
                         f"turns linear), got {loss_scale!r}")
    if output not in ("rgb", "silhouette"):
        raise ValueError(f"output: expected 'rgb' or 'silhouette', got {output!r}")
    r = scene.render
    target = np.asarray(target)
    expected = (r.height, r.width, 3)
    if output == "silhouette":
        if r.method != "soft":
            raise ValueError(f"output: 'silhouette' compares SoftRas coverage, which needs render.method "
                             f"'soft' (got {r.method!r}); set overrides={{'render': {{'method': 'soft'}}}}")
        expected = (r.height, r.width)
        if target.shape == expected + (1,):
            target = target[..., 0]
        if target.shape != expected:
            raise ValueError(f"target: a silhouette target is coverage of shape (H, W) = {expected} "
                             f"(the scene's render.height, render.width), got {target.shape}")
    elif target.shape != expected:
        hint = ""
        if target.ndim == 3 and target.shape[:2] == expected[:2] and target.shape[2] == 4:
            hint = " (drop the alpha channel: target[..., :3])"
        elif target.ndim == 3 and target.shape[:2] != expected[:2]:
            hint = (f"; render the scene at the target's size with "
                    f"overrides={{'render': {{'width': {target.shape[1]}, 'height': {target.shape[0]}}}}}")
        raise ValueError(f"target: expected shape (H, W, 3) = {expected} (the scene's render.height, "
                         f"render.width), got {target.shape}{hint}")
    if not np.issubdtype(target.dtype, np.floating):
        raise ValueError(f"target: expected linear float radiance, got dtype {target.dtype}; for an "
                         "8-bit sRGB image use jaxgfx.fit.srgb_to_linear(image)")
    if not np.all(np.isfinite(target)):
        raise ValueError(f"target: {int(np.sum(~np.isfinite(target)))} values are NaN or inf; "
                         "the target must be finite")
    channels = 1 if output == "silhouette" else 3
    if output == "silhouette":
        target = target[..., None]
    weights = None
    if mask is not None:
        m = np.asarray(mask)
        if m.shape == expected[:2]:
            m = m[..., None]
        if m.ndim != 3 or m.shape[:2] != expected[:2] or m.shape[2] not in (1, channels):
            raise ValueError(f"mask: expected shape (H, W), (H, W, 1) or (H, W, {channels}) with (H, W) = "
                             f"{expected[:2]}, got {np.shape(mask)}")
        m = np.broadcast_to(m.astype(np.float64), target.shape)
        if not np.all(np.isfinite(m)) or np.any(m < 0):
            raise ValueError("mask: weights must be finite and >= 0 (True/1 = counts, False/0 = ignored)")
        if not np.any(m > 0):
            raise ValueError("mask: every weight is 0, so no pixel would be compared; mask in some pixels")
        weights = jnp.asarray(m, scene.dtype)

    specs, z0, offset = [], [], 0
    for path in paths:
        p = _make_param(scene, path, bounds.get(path))
        if path in starts:
            start = np.asarray(starts[path], np.float64)
        elif p.kind == "pose":
            start = np.zeros(6)  # the mesh as loaded
        else:
            start = np.asarray(scene.get(path), np.float64)
        if start.shape != p.shape:
            raise ValueError(f"params[{path!r}]: expected a start of shape {p.shape}, got {start.shape}")
        _check_start(p, start)
        p = dataclasses.replace(p, offset=offset)
        offset += p.size
        specs.append(p)
        z0.append(p.to_z(start))
    dtype = scene.dtype
    z0 = jnp.asarray(np.concatenate(z0), dtype)
    # The problem's scene holds the starting values (a direction's tangent frame is built at its
    # start); a pose starts from the vertices as loaded, its start is in z0.
    for path, start in starts.items():
        if not _POSE.fullmatch(path):
            scene = scene.with_value(path, np.asarray(start, np.float64))
    # The file name is static metadata the renderers never read; dropping it lets fits of the same
    # scene loaded from different files share one compiled step.
    problem = FitProblem(scene=dataclasses.replace(scene, source=None), target=jnp.asarray(target, dtype), weights=weights,
                         key=_as_key(key, scene), scale=jnp.ones(offset, dtype), params=tuple(specs),
                         loss=loss, loss_scale=float(loss_scale), output=output, jac=jac)
    return problem, z0


# --------------------------------------------------------------------------------------------
# Solvers behind one interface: init(fn, y, args, ...) / step(...) / terminate(...), state with
# the loss of the point that step returned.


class _AdamState(eqx.Module):
    y_eval: Array
    m: Array
    v: Array
    t: Array
    f: Array
    grad: Array


class _Adam(eqx.Module):
    """Adam (Kingma and Ba 2015) with learning rate ``lr * decay**t``, in the optimistix solver
    shape. ``step`` evaluates the loss at the pending point, returns that point (so the recorded
    loss belongs to the returned parameters) and moves the pending point."""

    learning_rate: float
    decay: float = 1.0
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        z = jnp.zeros_like(y)
        return _AdamState(y, z, z, jnp.array(0, jnp.int32), jnp.zeros((), y.dtype), z)

    def step(self, fn, y, args, options, state, tags):
        (f, aux), g = jax.value_and_grad(fn, has_aux=True)(state.y_eval, args)
        t = state.t + 1
        m = self.b1 * state.m + (1 - self.b1) * g
        v = self.b2 * state.v + (1 - self.b2) * g * g
        m_hat = m / (1 - self.b1 ** t.astype(y.dtype))
        v_hat = v / (1 - self.b2 ** t.astype(y.dtype))
        lr = self.learning_rate * self.decay ** (t - 1).astype(y.dtype)
        new = state.y_eval - lr * m_hat / (jnp.sqrt(v_hat) + self.eps)
        return state.y_eval, _AdamState(new, m, v, t, f, g), aux

    def terminate(self, fn, y, args, options, state, tags):
        return jnp.array(False), optx.RESULTS.successful


def _least_squares_fn(u, problem: FitProblem):
    return problem.residual(u), None


def _scalar_fn(u, problem: FitProblem):
    r = problem.residual(u)
    return 0.5 * jnp.sum(r * r), None


def _make_solver(solver: str, rtol: float, atol: float, learning_rate: float, decay: float):
    if solver == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=lx.QR())
    if solver == "gauss_newton":
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lx.AutoLinearSolver(well_posed=None))
    if solver == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if solver == "adam":
        return _Adam(learning_rate=learning_rate, decay=decay)
    raise ValueError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")


def _objective(solver) -> Any:
    return _least_squares_fn if isinstance(solver, optx.AbstractLeastSquaresSolver) else _scalar_fn


def _options(jac: str) -> dict:
    # least squares read "jac" (how the Jacobian is built), minimisers "autodiff_mode" (how the
    # gradient is).
    return {"jac": jac, "autodiff_mode": jac}


def _full_state(solver, problem, y, jac, dynamic_state):
    """Rebuild the solver state from its arrays: the static part (jaxprs, structure) is made again
    by ``init`` inside the trace, so a jitted step takes only arrays and is reused across fits."""
    fn = _objective(solver)
    f_struct, aux_struct = jax.eval_shape(lambda: fn(y, problem))
    state = solver.init(fn, y, problem, _options(jac), f_struct, aux_struct, frozenset())
    if dynamic_state is None:
        return state
    _, static = eqx.partition(state, eqx.is_array)
    return eqx.combine(dynamic_state, static)


def _state_loss(state) -> Array:
    """``0.5 |r|^2`` at the point the last step returned."""
    if isinstance(state, _AdamState):
        return state.f
    info = state.f_info
    if hasattr(info, "residual"):
        return 0.5 * jnp.sum(info.residual**2)
    return info.f


def _state_grad(state) -> Array | None:
    """The minimisers' gradient at the point the last step returned (``None`` for least squares)."""
    if isinstance(state, _AdamState):
        return state.grad
    info = state.f_info
    return getattr(info, "grad", None) if not hasattr(info, "residual") else None


@eqx.filter_jit
def _init(solver, problem, y, jac):
    state = _full_state(solver, problem, y, jac, None)
    return eqx.filter(state, eqx.is_array)


@eqx.filter_jit
def _step(solver, problem, y, dynamic_state, jac):
    fn = _objective(solver)
    state = _full_state(solver, problem, y, jac, dynamic_state)
    y_new, state, _ = solver.step(fn, y, problem, _options(jac), state, frozenset())
    done, result = solver.terminate(fn, y_new, problem, _options(jac), state, frozenset())
    pending = state.y_eval
    finite = jnp.all(jnp.isfinite(y_new)) & jnp.all(jnp.isfinite(pending)) & jnp.isfinite(_state_loss(state))
    return (y_new, eqx.filter(state, eqx.is_array), done, result._value, _state_loss(state), pending, finite,
            _state_grad(state))


_PROBES = 4  # random cotangents of the reverse-mode probe


@eqx.filter_jit
def _probe(problem: FitProblem, z, jac: str):
    """Residual, Jacobian column norms and column finiteness at ``z`` (unscaled).

    ``"fwd"``: the exact columns, one forward pass per number. ``"bwd"`` (renderers that only
    differentiate in reverse mode, such as ``soft``): ``J^T w`` for a few Gaussian ``w``, one
    reverse pass each; ``E[(J^T w)_j^2] = |J_j|^2``, so the mean square estimates the squared
    column norm, and a column that is exactly zero gives exactly zero for every ``w`` (a non-zero
    one gives zero with probability 0).
    """
    if jac == "fwd":
        # The residual comes out of the same forward passes as the Jacobian (aux), not from a
        # separate render: a path-traced render is another program to compile.
        J, r = jax.jacfwd(lambda z: (problem.residual_z(z),) * 2, has_aux=True)(z)
        return r, jnp.sqrt(jnp.sum(J * J, axis=0)), jnp.all(jnp.isfinite(J), axis=0)
    r, pullback = jax.vjp(problem.residual_z, z)
    w = jax.random.normal(jax.random.key(0), (_PROBES,) + r.shape, r.dtype)
    (JTw,) = jax.vmap(pullback)(w)
    return r, jnp.sqrt(jnp.mean(JTw * JTw, axis=0)), jnp.all(jnp.isfinite(JTw), axis=0)


def _probe_checked(problem: FitProblem, z, jac: str, solver: str):
    try:
        return jax.device_get(_probe(problem, z, jac))
    except TypeError as e:
        if "custom_vjp" not in str(e) or jac != "fwd":
            raise
        method = problem.scene.render.method
        raise ValueError(
            f"solver: the {method!r} renderer differentiates only in reverse mode (a custom_vjp), so "
            f"{solver!r} cannot build its forward-mode Jacobian; use solver='bfgs' or 'adam' (one "
            "reverse pass per step), or jac='bwd' (one reverse pass per pixel value: slow)") from None


@eqx.filter_jit
def _render_at(problem: FitProblem, z):
    return problem.image(z)


# --------------------------------------------------------------------------------------------
# The result.


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What a fit found and how it went.

    Attributes:
      values: key path -> fitted value (numpy, the scene's dtype).
      scene: the scene with the fitted values set.
      loss: final loss, the (weighted) mean of the squared residual (``"l2"``: mean squared error).
      steps: solver steps taken (each renders once and differentiates once).
      history: the loss before the first step and after every step (``steps + 1`` entries).
      value_history: the values after each entry of ``history`` (for pictures of the progress).
      stopped: why it stopped, one of :data:`STOPPED`.
      message: the same in words (for ``"nonfinite"``: where the NaN appeared).
      seconds: wall-clock time of the whole fit, compilation included.
      compile_seconds: time of the probe and the first step (where compilation happens).
      solver: the solver's name.
    """

    values: dict[str, np.ndarray]
    scene: Scene
    loss: float
    steps: int
    history: np.ndarray
    value_history: list[dict[str, np.ndarray]]
    stopped: str
    message: str
    seconds: float
    compile_seconds: float
    solver: str

    @property
    def converged(self) -> bool:
        return self.stopped == "converged"

    def __repr__(self) -> str:
        vals = ", ".join(f"{k}={np.round(v, 5).tolist()}" for k, v in self.values.items())
        return (f"FitResult({self.stopped}, steps={self.steps}, loss={self.loss:.3g}, "
                f"seconds={self.seconds:.2f}, {vals})")


class FitError(RuntimeError):
    """Raised by ``fit(..., throw=True)`` when the fit did not converge; ``.result`` has the rest."""

    def __init__(self, message: str, result: FitResult):
        super().__init__(message)
        self.result = result


def _values_np(problem: FitProblem, z) -> dict[str, np.ndarray]:
    vals = jax.device_get(problem.values(jnp.asarray(z)))
    return {p.path: np.asarray(vals[p.path]) for p in problem.params}


def _labels(problem: FitProblem) -> list[str]:
    return [lab for p in problem.params for lab in p.labels()]


def _diagnose(problem: FitProblem, z_ok, candidates, step: int, jac: str) -> str:
    """Say where a NaN came from: the parameters, the image, or the derivatives.

    ``z_ok`` is the last point with a finite loss; ``candidates`` the points the failing step
    returned or will try next."""
    labels = _labels(problem)
    for z_bad in candidates:
        z_bad = np.asarray(z_bad)
        bad_params = [labels[i] for i in np.flatnonzero(~np.isfinite(z_bad))]
        if not bad_params:
            img = np.asarray(jax.device_get(_render_at(problem, jnp.asarray(z_bad))))
            bad = ~np.isfinite(img).all(-1)
            if bad.any():
                rows, cols = np.nonzero(bad)
                vals = {k: np.round(v, 6).tolist() for k, v in _values_np(problem, z_bad).items()}
                return (f"nonfinite: at step {step} the render has {int(bad.sum())} NaN/inf pixels (first "
                        f"at row {rows[0]}, column {cols[0]}) at the values {vals}")
            continue
        # The move went non-finite: look at the derivatives at the last good point.
        _, _, finite = jax.device_get(_probe(problem, jnp.asarray(z_ok), jac))
        bad_cols = [labels[i] for i in np.flatnonzero(~finite)]
        where = (f"the derivative with respect to {', '.join(bad_cols)} is not finite at the last good "
                 "values" if bad_cols else "the derivatives at the last good values are finite, the "
                 "solver's update was not")
        return f"nonfinite: at step {step} the update of {', '.join(bad_params)} became NaN/inf ({where})"
    return f"nonfinite: at step {step} the loss or its derivative became NaN/inf"


def _check_start_derivatives(problem, z0, labels, r0, norms, finite, what: str) -> None:
    """ValueError for a start whose render is NaN, whose derivatives are NaN, or a parameter whose
    derivative is exactly zero (it does not affect the image)."""
    if not np.all(np.isfinite(r0)):
        img = np.asarray(jax.device_get(_render_at(problem, z0)))
        bad = ~np.isfinite(img).all(-1)
        if bad.any():
            rows, cols = np.nonzero(bad)
            raise ValueError(f"scene: the render at the starting values has {int(bad.sum())} NaN/inf pixels "
                             f"(first at row {rows[0]}, column {cols[0]}); fix the scene or the start")
        raise ValueError("scene: the loss at the starting values is not finite; fix the scene or the start")
    if not np.all(finite):
        bad = [labels[i] for i in np.flatnonzero(~finite)]
        raise ValueError(f"params: the derivative of the image with respect to {', '.join(bad)} is NaN/inf "
                         "at the start; move the start away from the singular value")
    zero_mask = np.asarray(norms) == 0
    for p in problem.params:
        # A mesh's vertex positions: a vertex hidden from the camera has a zero column, which is
        # normal (exactly so through the hard rasterizer); only a mesh none of whose vertices
        # affects the image is refused. Those columns keep scale 1 and the vertices stay put.
        if p.path.endswith(".vertices") and not zero_mask[p.offset:p.offset + p.size].all():
            zero_mask[p.offset:p.offset + p.size] = False
    zero = [labels[i] for i in np.flatnonzero(zero_mask)]
    if zero:
        raise ValueError(f"params: {', '.join(zero)} does not affect the image at the start (its {what} "
                         "is exactly zero), so it cannot be recovered from it; drop it from params, or "
                         "change the scene or start so that it is visible (in view, lit, term enabled)")


def _default_tolerances(dtype) -> tuple[float, float]:
    # Termination is elementwise (optimistix.cauchy_termination): |du| < atol + rtol |u| and
    # |dr| < atol + rtol |r| per pixel value. A float32 render has rounding noise of about
    # 1e-7 per value (eps 1.2e-7 times values ~ 1), so atol must be above that or a converged
    # fit never stops; float64 can go 8 orders further.
    if jnp.dtype(dtype) == jnp.float64:
        return 1e-9, 1e-12
    return 1e-5, 1e-6


def fit(
    scene: Scene,
    target: Float[ArrayLike, "H W 3"],
    params: Sequence[str] | Mapping[str, ArrayLike],
    *,
    solver: str = "lm",
    loss: str = "l2",
    loss_scale: float = 0.1,
    mask: ArrayLike | None = None,
    max_steps: int = 50,
    rtol: float | None = None,
    atol: float | None = None,
    key: PRNGKeyArray | int | None = None,
    bounds: Mapping[str, tuple] | None = None,
    throw: bool = False,
    progress: bool = False,
    jac: str | None = None,
    learning_rate: float = 0.05,
    decay: float = 1.0,
    output: str = "rgb",
) -> FitResult:
    """Fit the scene leaves named in ``params`` so that ``render(scene)`` matches ``target``.

    Args:
      scene: the scene with starting values (and everything that is not fitted).
      target: linear radiance ``(H, W, 3)`` at the scene's ``render.height`` x ``render.width``.
      params: key paths to fit (``["materials.ball.diffuse", "lights[0].position"]``), or a dict
        from key path to a starting value (default: the value in ``scene``).
      solver: ``"lm"`` (Levenberg-Marquardt), ``"gauss_newton"``, ``"bfgs"`` or ``"adam"``.
      loss: ``"l2"``, ``"huber"`` or ``"cauchy"``; ``loss_scale`` is the residual at which the
        robust ones stop growing quadratically.
      mask: weights ``(H, W)`` or ``(H, W, 3)``, 0 where a pixel is ignored.
      max_steps: the most solver steps (each step renders once and differentiates once).
      rtol, atol: termination tolerances on the change of the (scaled) parameters and of each
        residual value (optimistix's Cauchy criterion); defaults depend on the scene's dtype.
      key: PRNG key (or int seed) for every render of the fit; ``None`` uses ``render.seed``.
      bounds: ``{path: (lo, hi)}`` to replace the default domain (either end may be ``None``).
      throw: raise :class:`FitError` when the fit stops for any reason but convergence.
      progress: show a tqdm progress bar on stderr.
      jac: how derivatives are taken: ``"fwd"`` (forward mode, one pass per number fitted; the
        default for the least-squares solvers) or ``"bwd"`` (reverse mode; the default for
        ``"bfgs"`` and ``"adam"``, which need one gradient per step). Every renderer works in
        both: ``soft`` is rendered with its forward-mode sums under ``"fwd"``, and the path
        tracer's bounded-depth render has a JVP (its unbounded ``max_depth = -1`` has no
        reverse mode).
      learning_rate, decay: Adam's step size and its per-step decay factor.
      output: ``"rgb"`` compares ``render(scene)`` with ``target``; ``"silhouette"`` (method
        ``soft``) compares the SoftRas coverage of the scene's triangles with an ``(H, W)``
        coverage target: pose from a silhouette.

    Returns:
      A :class:`FitResult`. A NaN never passes silently: the fit stops with ``stopped="nonfinite"``
      and ``message`` says where, and the values are the last finite ones.

    Raises:
      ValueError: bad input (unknown key path, wrong target shape, ...) or a parameter whose
        Jacobian is exactly zero at the start (it does not affect the image, so it cannot be fitted).
    """
    t_start = time.perf_counter()
    _cache.enable()  # the persistent compilation cache, as render() turns it on
    if solver not in SOLVERS:
        raise ValueError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps: expected a positive int, got {max_steps!r}")
    if jac is None:
        jac = "fwd" if solver in ("lm", "gauss_newton") else "bwd"
    if jac not in ("fwd", "bwd"):
        raise ValueError(f"jac: expected 'fwd', 'bwd' or None, got {jac!r}")
    problem, z0 = fit_problem(scene, target, params, loss=loss, loss_scale=loss_scale, mask=mask,
                              key=key, bounds=bounds, output=output, jac=jac)
    d_rtol, d_atol = _default_tolerances(scene.dtype)
    rtol = d_rtol if rtol is None else float(rtol)
    atol = d_atol if atol is None else float(atol)
    opt = _make_solver(solver, rtol, atol, learning_rate, decay)

    labels = _labels(problem)
    if solver != "adam":
        # Probe: loss, Jacobian column norms and finiteness at the start; then scale
        # u = |J_j| z_j (unit Jacobian columns), the scale rounded to a power of two so that
        # u / scale gives back z exactly in floating point. BFGS gains as much as LM: its first
        # steps use an identity Hessian, which is only sensible in scaled coordinates (in the
        # benchmark's solver table unscaled BFGS needed 30-80 steps more on the same cases).
        r0, norms, finite = _probe_checked(problem, z0, jac, solver)
        _check_start_derivatives(problem, z0, labels, r0, norms, finite, "Jacobian")
        scale = np.exp2(np.round(np.log2(np.where(norms > 0, norms, 1.0))))  # hidden vertices: 1
        problem = eqx.tree_at(lambda p: p.scale, problem, jnp.asarray(scale, scene.dtype))
        history = [float(problem.mean_loss(jnp.asarray(r0)))]
    else:
        # Adam is invariant to a diagonal scaling and its learning rate is stated in z units, so
        # it runs unscaled and needs no probe: its first step evaluates the loss and gradient at
        # the start, checked like the probe's Jacobian (no effect = an exactly zero gradient).
        history = []
    y = z0 * problem.scale
    value_history = [_values_np(problem, z0)]
    dyn = _init(opt, problem, y, jac)
    stopped, message, steps = "max_steps", "", 0
    compile_seconds = None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_steps, desc=f"fit ({solver})", file=sys.stderr, leave=False)
    n_values = problem.target.size if problem.weights is None else float(jnp.sum(problem.weights))
    try:
        for k in range(1, max_steps + 1):
            y_new, dyn_new, done, result, half_ss, pending, ok, grad = _step(opt, problem, y, dyn, jac)
            ok, done, result, half_ss = jax.device_get((ok, done, result, half_ss))
            if compile_seconds is None:
                compile_seconds = time.perf_counter() - t_start
            if not history:  # Adam's first step: the loss and gradient at the start
                loss0 = 2 * float(half_ss) / n_values
                g = np.asarray(grad)
                # (at an exact optimum every gradient is 0: nothing to check, nothing to do)
                _check_start_derivatives(problem, z0, labels, np.array([loss0]),
                                         np.abs(g) if loss0 > 0 else np.ones_like(g), np.isfinite(g),
                                         "gradient")
                history.append(loss0)
            if not ok:
                stopped = "nonfinite"
                scale = np.asarray(problem.scale)
                message = _diagnose(problem, y / problem.scale,
                                    [np.asarray(y_new) / scale, np.asarray(pending) / scale], k, jac)
                break
            y, dyn, steps = y_new, dyn_new, k
            history.append(2 * float(half_ss) / n_values)
            value_history.append(_values_np(problem, y / problem.scale))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{history[-1]:.3g}")
            if int(result) != 0:
                stopped = "failed"
                message = f"failed at step {k}: {_result_message(int(result))}"
                break
            if bool(done):
                stopped = "converged"
                message = (f"converged after {k} steps: parameters and residuals changed by less than "
                           f"atol + rtol * |value| (rtol={rtol:g}, atol={atol:g})")
                break
        else:
            message = (f"stopped at max_steps={max_steps} before the convergence test (rtol={rtol:g}, "
                       f"atol={atol:g}) passed" if solver != "adam" else
                       f"ran its budget of max_steps={max_steps} steps (Adam has no convergence test)")
    except KeyboardInterrupt:
        stopped, message = "interrupted", f"interrupted after {steps} steps; values are the last accepted ones"
    finally:
        if bar is not None:
            bar.close()
    if compile_seconds is None:
        compile_seconds = time.perf_counter() - t_start
    z_final = y / problem.scale
    values = _values_np(problem, z_final)
    fitted_scene = dataclasses.replace(problem.scene_at(jnp.asarray(z_final)), source=scene.source)
    res = FitResult(values=values, scene=fitted_scene, loss=history[-1], steps=steps,
                    history=np.asarray(history), value_history=value_history, stopped=stopped,
                    message=message, seconds=time.perf_counter() - t_start,
                    compile_seconds=compile_seconds, solver=solver)
    if stopped == "nonfinite":
        warnings.warn(f"jaxgfx.fit: {message}", RuntimeWarning, stacklevel=2)
    if throw and stopped != "converged":
        raise FitError(f"jaxgfx.fit did not converge: {message}", res)
    return res


def _result_message(index: int) -> str:
    """optimistix's message for a RESULTS index (first paragraph)."""
    messages = optx.RESULTS._index_to_message
    text = messages[index] if 0 <= index < len(messages) else f"optimistix result {index}"
    return text.split("\n\n")[0].replace("\n", " ")


# --------------------------------------------------------------------------------------------
# sRGB (IEC 61966-2-1) for 8-bit targets.


def srgb_to_linear(image: ArrayLike) -> np.ndarray:
    """sRGB-encoded values (uint8 0..255, or floats in [0, 1]) to linear radiance (the EOTF)."""
    x = np.asarray(image)
    x = x.astype(np.float64) / 255.0 if np.issubdtype(x.dtype, np.integer) else x.astype(np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(image: ArrayLike) -> np.ndarray:
    """Linear radiance (clipped to [0, 1]) to sRGB-encoded floats in [0, 1] (the inverse EOTF)."""
    x = np.clip(np.asarray(image, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


# --------------------------------------------------------------------------------------------
# ``jaxgfx.fit`` names both this module and the function (SCENES.md: ``jaxgfx.fit(scene, ...)``).
# Importing the submodule binds the *module* to the package attribute ``jaxgfx.fit``, which would
# shadow the function after first use; making the module callable keeps ``jaxgfx.fit(...)``
# working either way.


class _CallableModule(type(sys)):
    def __call__(self, *args, **kwargs) -> FitResult:
        return fit(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
