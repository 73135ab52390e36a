"""Parameters of a fit: key path, shape, and the map from unconstrained ``z`` to the domain."""

from __future__ import annotations

import dataclasses
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..scene._paths import get_path, parse_path
from ..scene._types import Mesh, Scene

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
        if field in ("near", "far", "fx", "fy", "ortho_height"):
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
