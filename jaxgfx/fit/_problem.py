"""The fit problem: parameters -> image -> residual, as one pytree."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ..scene._types import Scene
from ._params import _POSE, _check_start, _make_param, _Param

LOSSES = ("l2", "huber", "cauchy")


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
            from ..soft import render_soft

            return render_soft(s, self.key, mode=mode).astype(z.dtype)
        from ..render import render_fn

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
    from ..raster import vertex_stage, view_projection
    from ..soft import soft_silhouette
    from ..tessellate import scene_triangles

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
    from ..render import render_fn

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
