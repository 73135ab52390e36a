"""Transformation matrices, homogeneous coordinates and the camera matrices of the course.

All matrices are 4x4, row-major, and act on *column* vectors from the left: ``p' = M @ p``
(lecture notes 1.2). Composition therefore reads right to left: ``translate(t) @ rotate_z(a)``
first rotates, then translates. Angles are in radians; rotations are right-handed and active
(they move points, counter-clockwise when looking down the axis towards the origin).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._safe import safe_normalize

__all__ = [
    "rotate_x",
    "rotate_y",
    "rotate_z",
    "rotate_axis",
    "translate",
    "scale",
    "shear",
    "compose",
    "look_at",
    "look_along",
    "perspective",
    "perspective_fov",
    "frustum",
    "orthographic",
    "pinhole",
    "viewport",
    "to_homogeneous",
    "from_homogeneous",
    "transform_points",
    "transform_vectors",
    "transform_normals",
    "local_to_world",
    "local_to_world_affine",
    "MatrixDescription",
    "describe_matrix",
]

Mat4 = Float[Array, "4 4"]


def _embed3(m3: Array) -> Mat4:
    out = jnp.eye(4, dtype=m3.dtype)
    return out.at[:3, :3].set(m3)


def _scalar(theta: ArrayLike, name: str = "theta", fn: str = "rotate") -> Array:
    t = jnp.asarray(theta)
    if t.ndim != 0:
        # Stacking per-entry arrays would give a (3, 3, B) block that fails deep in jnp.
        raise ValueError(f"{fn}: {name} must be a scalar angle in radians, got shape {t.shape}; "
                         f"for a batch of angles use jax.vmap({fn})")
    if not jnp.issubdtype(t.dtype, jnp.floating):
        t = t.astype(jnp.float32)
    return t


def _shaped(x: ArrayLike, shape: tuple[int, ...], name: str, fn: str, dtype=None) -> Array:
    """``x`` as a float array of exactly ``shape``, or a ValueError naming the argument.

    Shapes are static, so the check costs nothing under ``jit``; without it a wrong length is
    either broadcast silently (a length-1 translation) or clamped by an out-of-range gather.
    """
    a = jnp.asarray(x, jnp.result_type(float) if dtype is None else dtype)
    if a.shape != shape:
        hint = "; for a batch use jax.vmap" if a.ndim > len(shape) else ""
        raise ValueError(f"{fn}: {name} must have shape {shape}, got {a.shape}{hint}")
    return a


def _float_points(p: ArrayLike, m: ArrayLike, width: int, name: str, fn: str) -> Array:
    """Points ``(..., width)`` as a float array: integer points would otherwise have the matrix
    cast to their integer dtype and its entries truncated (a rotation by 0.5 rad becoming 0)."""
    p = jnp.asarray(p)
    if p.ndim < 1 or p.shape[-1] != width:
        raise ValueError(f"{fn}: {name} must have shape (..., {width}), got {p.shape}")
    if not jnp.issubdtype(p.dtype, jnp.floating):
        m_dtype = jnp.asarray(m).dtype if m is not None else None
        p = p.astype(m_dtype if m_dtype is not None and jnp.issubdtype(m_dtype, jnp.floating)
                     else jnp.result_type(float))
    return p


def _matrix(m: ArrayLike, shape: tuple[int, int], fn: str, name: str = "m") -> Array:
    a = jnp.asarray(m)
    if a.shape != shape:
        raise ValueError(f"{fn}: {name} must be a {shape[0]}x{shape[1]} matrix, got shape {a.shape}")
    return a


def rotate_x(theta: Float[ArrayLike, ""]) -> Mat4:
    """Rotation by ``theta`` radians about +x (lecture notes 1.1, R_x)."""
    t = _scalar(theta, fn="rotate_x")
    c, s = jnp.cos(t), jnp.sin(t)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    return _embed3(jnp.stack([
        jnp.stack([one, zero, zero]),
        jnp.stack([zero, c, -s]),
        jnp.stack([zero, s, c]),
    ]))


def rotate_y(theta: Float[ArrayLike, ""]) -> Mat4:
    """Rotation by ``theta`` radians about +y (lecture notes 1.1, R_y)."""
    t = _scalar(theta, fn="rotate_y")
    c, s = jnp.cos(t), jnp.sin(t)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    return _embed3(jnp.stack([
        jnp.stack([c, zero, s]),
        jnp.stack([zero, one, zero]),
        jnp.stack([-s, zero, c]),
    ]))


def rotate_z(theta: Float[ArrayLike, ""]) -> Mat4:
    """Rotation by ``theta`` radians about +z (lecture notes 1.1, R_z)."""
    t = _scalar(theta, fn="rotate_z")
    c, s = jnp.cos(t), jnp.sin(t)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    return _embed3(jnp.stack([
        jnp.stack([c, -s, zero]),
        jnp.stack([s, c, zero]),
        jnp.stack([zero, zero, one]),
    ]))


def rotate_axis(axis: Float[ArrayLike, "3"], theta: Float[ArrayLike, ""]) -> Mat4:
    """Rotation by ``theta`` about the unit ``axis`` (Rodrigues' formula)."""
    k = safe_normalize(_shaped(axis, (3,), "axis", "rotate_axis"))
    t = jnp.asarray(_scalar(theta, fn="rotate_axis"), k.dtype)
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], k.dtype)
    r = jnp.eye(3, dtype=k.dtype) + jnp.sin(t) * kx + (1 - jnp.cos(t)) * (kx @ kx)
    return _embed3(r)


def translate(t: Float[ArrayLike, "3"]) -> Mat4:
    """Translation by ``t`` (homogeneous coordinates make it a matrix: lecture notes 1.2)."""
    t = _shaped(t, (3,), "t", "translate")
    return jnp.eye(4, dtype=t.dtype).at[:3, 3].set(t)


def scale(s: Float[ArrayLike, "3"] | float) -> Mat4:
    """Scaling by ``s = (s1, s2, s3)`` (or one number for all three axes).

    The lecture notes print this matrix as diag(s1, s1, s3); the middle entry is s2.
    """
    s = jnp.asarray(s, jnp.result_type(float))
    if s.shape not in ((), (3,)):
        raise ValueError(f"scale: s must be one number or shape (3,), got shape {s.shape}")
    s = jnp.broadcast_to(s, (3,))
    return _embed3(jnp.diag(s))


def shear(
    *, xy: float = 0.0, xz: float = 0.0, yx: float = 0.0, yz: float = 0.0, zx: float = 0.0,
    zy: float = 0.0,
) -> Mat4:
    """Shear matrix: ``xz = a`` means x' = x + a z, and so on for the other pairs.

    Exam answers 3's T4 is ``shear(xz=1, yz=1)``: points slide parallel to the xy-plane by an
    amount proportional to their height z.
    """
    m = jnp.array([[1.0, xy, xz], [yx, 1.0, yz], [zx, zy, 1.0]], jnp.result_type(float))
    return _embed3(m)


def compose(*matrices: Mat4) -> Mat4:
    """``compose(A, B, C) = A @ B @ C``: C is applied first (right to left, like the maths)."""
    if not matrices:
        return jnp.eye(4, dtype=jnp.result_type(float))
    out = _matrix(matrices[0], (4, 4), "compose", "matrices[0]")
    for i, m in enumerate(matrices[1:], 1):
        out = out @ _matrix(m, (4, 4), "compose", f"matrices[{i}]")
    return out


def look_at(
    eye: Float[ArrayLike, "3"], target: Float[ArrayLike, "3"], up: Float[ArrayLike, "3"]
) -> Mat4:
    """World-to-camera matrix: the camera at ``eye`` looks down its -z towards ``target``, +y up.

    Rows are the camera's right, up and backward axes in world coordinates, so
    ``look_at(...) @ [target, 1]`` lies on the camera's -z axis.
    """
    eye = _shaped(eye, (3,), "eye", "look_at")
    target = _shaped(target, (3,), "target", "look_at", eye.dtype)
    up = _shaped(up, (3,), "up", "look_at", eye.dtype)
    return _view_matrix(eye, eye - target, up, "look_at", "eye and target are the same point")


def look_along(
    eye: Float[ArrayLike, "3"], direction: Float[ArrayLike, "3"], up: Float[ArrayLike, "3"]
) -> Mat4:
    """:func:`look_at` for a camera at ``eye`` looking along ``direction`` (any length).

    The same matrix as ``look_at(eye, eye + direction, up)``, without forming ``eye +
    direction``: far from the origin that sum rounds (in float32 a unit direction is lost
    entirely beyond about 1.7e7), and so does the direction recovered from it."""
    eye = _shaped(eye, (3,), "eye", "look_along")
    direction = _shaped(direction, (3,), "direction", "look_along", eye.dtype)
    up = _shaped(up, (3,), "up", "look_along", eye.dtype)
    return _view_matrix(eye, -direction, up, "look_along", "direction is zero")


def _view_matrix(eye: Array, backward: Array, up: Array, fn: str, degenerate: str) -> Mat4:
    back = safe_normalize(backward)
    right = safe_normalize(jnp.cross(up, back))
    true_up = jnp.cross(back, right)
    rot = jnp.stack([right, true_up, back])
    if not isinstance(rot, jax.core.Tracer):
        # safe_normalize maps a zero vector to zero, so a degenerate pose would come back as a
        # singular matrix that projects everything to one point. Traced inputs (jit, grad) keep
        # the finite, gradient-safe result.
        r = np.asarray(rot)
        if not np.any(r[2]):
            raise ValueError(f"{fn}: {degenerate} ({np.asarray(eye).tolist()}); "
                             "the view direction is undefined")
        if not np.any(r[0]):
            raise ValueError(f"{fn}: up {np.asarray(up).tolist()} is parallel to the view "
                             f"direction {(-r[2]).tolist()}; choose an up not along it")
    # Assembled by concatenation rather than ``.at[].set``: XLA does not fold the index
    # arithmetic of a scatter (it starts from an iota), so on constant inputs a scatter
    # compiles to small kernels of its own where this folds to a constant.
    top = jnp.concatenate([rot, (-rot @ eye)[:, None]], axis=1)
    return jnp.concatenate([top, jnp.eye(4, dtype=eye.dtype)[3:]], axis=0)


def perspective(
    rx: Float[ArrayLike, ""], ry: Float[ArrayLike, ""], d0: Float[ArrayLike, ""],
    d1: Float[ArrayLike, ""],
) -> Mat4:
    """Perspective projection of lecture notes 3.1.2, camera space to clip space.

    ``rx = tan(fov_x / 2)`` and ``ry = tan(fov_y / 2)`` are the film's half-extents at unit
    distance; ``d0`` (near) and ``d1`` (far) are positive distances. After the divide by w,
    z = -d0 maps to NDC -1 and z = -d1 to +1.
    """
    rx, ry, d0, d1 = (jnp.asarray(v, jnp.result_type(float)) for v in (rx, ry, d0, d1))
    zero = jnp.zeros_like(d0)
    return jnp.stack([
        jnp.stack([1 / rx, zero, zero, zero]),
        jnp.stack([zero, 1 / ry, zero, zero]),
        jnp.stack([zero, zero, (d0 + d1) / (d0 - d1), 2 * d0 * d1 / (d0 - d1)]),
        jnp.stack([zero, zero, -jnp.ones_like(d0), zero]),
    ])


def perspective_fov(
    fov_y_deg: Float[ArrayLike, ""], aspect: float, near: Float[ArrayLike, ""],
    far: Float[ArrayLike, ""],
) -> Mat4:
    """``perspective`` from a vertical field of view in degrees and ``aspect = width / height``."""
    ry = jnp.tan(jnp.deg2rad(jnp.asarray(fov_y_deg, jnp.result_type(float))) / 2)
    return perspective(ry * aspect, ry, near, far)


def frustum(
    ax: Float[ArrayLike, ""], bx: Float[ArrayLike, ""], ay: Float[ArrayLike, ""],
    by: Float[ArrayLike, ""], d0: Float[ArrayLike, ""], d1: Float[ArrayLike, ""],
) -> Mat4:
    """Off-centre perspective projection, camera space to clip space.

    The film point ``(ax x + bx, ay y + by)`` at unit distance maps to NDC ``(x, y)``: the film
    window ``[bx - ax, bx + ax] x [by - ay, by + ay]`` (OpenGL's glFrustum at near = 1). With
    ``bx = by = 0`` it is :func:`perspective` ``(ax, ay, d0, d1)``; rows 2 and 3 are that
    matrix's, so depth behaves the same.
    """
    ax, bx, ay, by, d0, d1 = (jnp.asarray(v, jnp.result_type(float)) for v in (ax, bx, ay, by, d0, d1))
    zero = jnp.zeros_like(d0)
    return jnp.stack([
        jnp.stack([1 / ax, zero, bx / ax, zero]),
        jnp.stack([zero, 1 / ay, by / ay, zero]),
        jnp.stack([zero, zero, (d0 + d1) / (d0 - d1), 2 * d0 * d1 / (d0 - d1)]),
        jnp.stack([zero, zero, -jnp.ones_like(d0), zero]),
    ])


def orthographic(
    left: float, right: float, bottom: float, top: float, near: float, far: float
) -> Mat4:
    """Orthographic projection (OpenGL's glOrtho): the box maps to the NDC cube, z=-near to -1."""
    # glOrtho's own one-letter names, so the matrix reads as in its specification.
    l, r, b, t, n, f = (jnp.asarray(v, jnp.result_type(float)) for v in (left, right, bottom, top, near, far))  # noqa: E741
    zero = jnp.zeros_like(l)
    one = jnp.ones_like(l)
    return jnp.stack([
        jnp.stack([2 / (r - l), zero, zero, -(r + l) / (r - l)]),
        jnp.stack([zero, 2 / (t - b), zero, -(t + b) / (t - b)]),
        jnp.stack([zero, zero, -2 / (f - n), -(f + n) / (f - n)]),
        jnp.stack([zero, zero, zero, one]),
    ])


def pinhole(h: float = 1.0, a: float = 0.0, b: float = 0.0) -> Mat4:
    """The pinhole projection of lecture notes 3.1.1 with film distance ``h`` and offset (a, b).

    It maps (x, y, z, 1) to (h x + a z, h y + b z, h z, z): after the divide,
    P = (h x / z + a, h y / z + b, h). The notes print a and b in the fourth column, which would
    divide the offset by z too; the film offset has to be added after the divide, so here it
    multiplies z. With a = b = 0 and h = 1 this is the notes' first matrix up to the third row
    (which the notes leave as z, giving 1 instead of h after the divide).
    """
    return jnp.array(
        [[h, 0.0, a, 0.0], [0.0, h, b, 0.0], [0.0, 0.0, h, 0.0], [0.0, 0.0, 1.0, 0.0]],
        jnp.result_type(float),
    )


def viewport(width: int, height: int) -> Mat4:
    """NDC to window coordinates: (column, row, depth in [0, 1]), row 0 at the top.

    Pixel (i, j) (row, column) has its centre at window (j + 0.5, i + 0.5), which is NDC
    ``x = 2(j + 0.5)/width - 1``, ``y = 1 - 2(i + 0.5)/height`` (docs/conventions.md).
    """
    w, h = float(width), float(height)
    return jnp.array(
        [[w / 2, 0.0, 0.0, w / 2], [0.0, -h / 2, 0.0, h / 2], [0.0, 0.0, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0]],
        jnp.result_type(float),
    )


def to_homogeneous(p: Float[ArrayLike, "... 3"], w: float = 1.0) -> Float[Array, "... 4"]:
    """Append ``w`` (1 for points, 0 for directions: a point at infinity)."""
    p = _float_points(p, None, 3, "p", "to_homogeneous")  # an int p would truncate w = 0.5 to 0
    return jnp.concatenate([p, jnp.full(p.shape[:-1] + (1,), w, p.dtype)], axis=-1)


def from_homogeneous(p: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3"]:
    """Divide by w. Points at infinity (w = 0) give inf, as they should; use ``[..., :3]`` for directions."""
    p = _float_points(p, None, 4, "p", "from_homogeneous")
    return p[..., :3] / p[..., 3:4]


def transform_points(m: Mat4, p: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Apply an affine or projective 4x4 matrix to points (with the divide by w)."""
    p = _float_points(p, m, 3, "p", "transform_points")
    q = to_homogeneous(p) @ jnp.asarray(_matrix(m, (4, 4), "transform_points"), p.dtype).T
    return q[..., :3] / q[..., 3:4]


def transform_vectors(m: Mat4, v: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Apply the linear part of an affine matrix (directions do not translate)."""
    v = _float_points(v, m, 3, "v", "transform_vectors")
    return v @ jnp.asarray(_matrix(m, (4, 4), "transform_vectors"), v.dtype)[:3, :3].T


def transform_normals(m: Mat4, n: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Normals transform by the inverse transpose of the linear part; result is normalised."""
    n = _float_points(n, m, 3, "n", "transform_normals")
    inv_t = jnp.linalg.inv(jnp.asarray(_matrix(m, (4, 4), "transform_normals"), n.dtype)[:3, :3]).T
    return safe_normalize(n @ inv_t.T)


def local_to_world(
    rotation: Float[ArrayLike, "3 3"], translation: Float[ArrayLike, "3"]
) -> Mat4:
    """Object-to-world as one homogeneous matrix: first rotate, then translate."""
    r = _shaped(rotation, (3, 3), "rotation", "local_to_world")
    return translate(translation) @ _embed3(r)


def local_to_world_affine(
    rotation: Float[ArrayLike, "3 3"], translation: Float[ArrayLike, "3"],
    p_local: Float[ArrayLike, "... 3"],
) -> Float[Array, "... 3"]:
    """The same transform without homogeneous coordinates: ``p_world = R p_local + t``.

    A translation is not linear, so it cannot be a 3x3 matrix: it is a separate vector addition
    (exam answers 3). Chaining two such transforms needs ``R2 (R1 p + t1) + t2`` bookkeeping,
    which the 4x4 form turns into one matrix product.
    """
    r = jnp.asarray(rotation)
    if r.shape != (3, 3):
        raise ValueError(f"local_to_world_affine: rotation must have shape (3, 3), got {r.shape}")
    if not jnp.issubdtype(r.dtype, jnp.floating):
        # p is cast to r's dtype below: an int rotation would truncate the points and offset.
        r = r.astype(jnp.result_type(float))
    p = _float_points(p_local, r, 3, "p_local", "local_to_world_affine")
    t = _shaped(translation, (3,), "translation", "local_to_world_affine", r.dtype)
    return p.astype(r.dtype) @ r.T + t


@dataclasses.dataclass(frozen=True)
class MatrixDescription:
    """What a 4x4 matrix does, as found by :func:`describe_matrix`."""

    kind: str  # "identity" | "translation" | "rotation" | "scale" | "shear" | "projection" | ...
    text: str
    translation: tuple[float, float, float] | None = None
    axis: tuple[float, float, float] | None = None
    angle_deg: float | None = None
    scale: tuple[float, float, float] | None = None

    def __str__(self) -> str:
        return self.text


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:g}" for x in v) + ")"


def describe_matrix(m: Float[ArrayLike, "4 4"], *, atol: float = 1e-6) -> MatrixDescription:
    """Say in words what a 4x4 homogeneous matrix does to a point it left-multiplies.

    Recognises identity, pure translation, pure rotation (axis and signed angle, the axis chosen
    with its largest component positive), scale, shear, projection and general affine maps.
    """
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"describe_matrix: m must have shape (4, 4), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("describe_matrix: m contains NaN or inf")
    lin, t, bottom = a[:3, :3], a[:3, 3], a[3]
    eye = np.eye(3)
    if not np.allclose(bottom, [0, 0, 0, 1], atol=atol):
        return MatrixDescription(
            "projection",
            "projective map (bottom row is not [0 0 0 1]): points are divided by w = "
            f"{_fmt(bottom)} . p after the multiply",
        )
    has_t = not np.allclose(t, 0, atol=atol)
    if np.allclose(lin, eye, atol=atol):
        if not has_t:
            return MatrixDescription("identity", "identity: does nothing")
        return MatrixDescription("translation", f"translation by {_fmt(t)}", translation=tuple(t))
    parts = []
    desc: MatrixDescription | None = None
    if np.allclose(lin @ lin.T, eye, atol=1e-5) and np.linalg.det(lin) > 0:
        angle = math.acos(float(np.clip((np.trace(lin) - 1) / 2, -1.0, 1.0)))
        axis = np.array([lin[2, 1] - lin[1, 2], lin[0, 2] - lin[2, 0], lin[1, 0] - lin[0, 1]])
        if np.linalg.norm(axis) < 1e-9:  # angle = pi: axis from the symmetric part
            w, v = np.linalg.eigh((lin + eye) / 2)
            axis = v[:, np.argmax(w)]
        axis = axis / np.linalg.norm(axis)
        if axis[np.argmax(np.abs(axis))] < 0:
            axis, angle = -axis, -angle
        axis = np.where(np.abs(axis) < atol, 0.0, axis)
        names = {(1.0, 0.0, 0.0): "x", (0.0, 1.0, 0.0): "y", (0.0, 0.0, 1.0): "z"}
        axis_name = names.get(tuple(np.round(axis, 9)), _fmt(axis))
        deg = math.degrees(angle)
        parts.append(f"rotation by {deg:g} degrees about {axis_name}")
        desc = MatrixDescription("rotation", "", axis=tuple(axis), angle_deg=deg)
    elif np.allclose(lin, np.diag(np.diag(lin)), atol=atol):
        s = np.diag(lin)
        parts.append(f"scale by {_fmt(s)}")
        desc = MatrixDescription("scale", "", scale=tuple(s))
    elif np.allclose(np.diag(lin), 1, atol=atol) and (
        np.allclose(np.tril(lin, -1), 0, atol=atol) or np.allclose(np.triu(lin, 1), 0, atol=atol)
    ):
        names = "xyz"
        terms = [
            f"{names[i]} += {lin[i, j]:g} {names[j]}"
            for i in range(3) for j in range(3) if i != j and abs(lin[i, j]) > atol
        ]
        parts.append("shear: " + ", ".join(terms))
        desc = MatrixDescription("shear", "")
    else:
        parts.append("general linear map")
        desc = MatrixDescription("affine", "")
    if has_t:
        parts.append(f"then translation by {_fmt(t)}")
    return dataclasses.replace(
        desc, kind=desc.kind if not has_t else desc.kind + "+translation", text=", ".join(parts),
        translation=tuple(t) if has_t else None,
    )
