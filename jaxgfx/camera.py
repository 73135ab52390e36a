"""Camera rays (lecture notes 5.1): ``R(t) = A + (P - A) t`` with A the aperture (the camera
position) and P a point on the film, one unit in front of the camera.

Pixel ``(i, j)`` (row, column) has its centre at NDC ``x = 2(j + 0.5)/W - 1``,
``y = 1 - 2(i + 0.5)/H``; row 0 is the top of the image. Cameras from a pose matrix and
intrinsics (OpenCV, COLMAP): :func:`camera_from_matrix`; docs/cameras.md has the conventions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._core.rays import camera_basis, camera_ray
from .scene._load import _camera
from .scene._types import Camera

__all__ = ["pixel_centers_ndc", "film_points", "camera_rays", "sample_offsets", "ray_at",
           "camera_from_matrix", "camera_from_table"]


def pixel_centers_ndc(height: int, width: int, dtype=jnp.float32) -> Float[Array, "H W 2"]:
    """NDC ``(x, y)`` of every pixel centre."""
    j = (jnp.arange(width, dtype=dtype) + 0.5) / width
    i = (jnp.arange(height, dtype=dtype) + 0.5) / height
    x = 2 * j - 1
    y = 1 - 2 * i
    return jnp.stack(jnp.broadcast_arrays(x[None, :], y[:, None]), axis=-1)


def film_points(
    camera: Camera, ndc: Float[Array, "... 2"], aspect: float, *, width: int | None = None,
    height: int | None = None,
) -> Float[Array, "... 3"]:
    """World-space points P on the film plane for NDC positions: camera space z = -1 for a
    perspective camera, z = 0 (the plane of its rays' origins) for an orthographic one.

    ``width`` and ``height`` (pixels) are needed by a camera with intrinsics; otherwise
    ``aspect = width / height`` is enough."""
    if camera.has_intrinsics:
        if width is None or height is None:
            raise ValueError("film_points: a camera with intrinsics (fx, fy, cx, cy) needs the image "
                             "size; pass width= and height= in pixels")
        ax, bx, ay, by = camera.film_window(width, height)
    else:
        ax, bx, ay, by = camera.film_window(aspect, 1)
    world_to_cam = camera.world_to_camera()
    rot = world_to_cam[:3, :3]  # rows: right, up, back
    z = jnp.zeros_like(ndc[..., 0]) if camera.orthographic else -jnp.ones_like(ndc[..., 0])
    local = jnp.stack([ndc[..., 0] * ax + bx, ndc[..., 1] * ay + by, z], axis=-1)
    return camera.position + local @ rot


def camera_rays(
    camera: Camera, height: int, width: int, *, jitter: Float[Array, "... H W 2"] | None = None
) -> tuple[Float[Array, "... H W 3"], Float[Array, "... H W 3"]]:
    """``(origins, unit directions)`` of the rays through pixel centres (or jittered points).

    Perspective rays start at the camera position; orthographic ones on the film plane through
    it, all along the view axis.

    Args:
      jitter: offsets in pixel units in [-0.5, 0.5) added to each centre, with any leading
        sample dimensions (``(S, H, W, 2)`` for S samples per pixel).
    """
    for arg, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"camera_rays: {arg} must be a positive int (pixels), got {v!r}")
    dtype = camera.position.dtype
    ndc = pixel_centers_ndc(height, width, dtype)
    if jitter is not None:
        ndc = ndc + jitter * jnp.asarray([2.0 / width, -2.0 / height], dtype)
    o, d = camera_ray(camera_basis(camera, width, height), ndc[..., 0], ndc[..., 1])
    d = d.stack()
    if camera.orthographic:
        return o.stack(), d
    return jnp.broadcast_to(camera.position, d.shape), d


def sample_offsets(
    key: PRNGKeyArray, spp: int, height: int, width: int, *, stratified: bool = True,
    dtype=jnp.float32,
) -> Float[Array, "S H W 2"]:
    """Sub-pixel offsets in [-0.5, 0.5)^2 for ``spp`` samples (box filter; docs/conventions.md).

    ``spp = 1`` gives the pixel centre (offset 0), so one sample per pixel is the pinhole image.
    With ``stratified`` and a square ``spp`` the pixel is split into a sqrt(spp)^2 grid with one
    jittered sample per cell; otherwise samples are independent and uniform.
    """
    if spp == 1:
        return jnp.zeros((1, height, width, 2), dtype)
    u = jax.random.uniform(key, (spp, height, width, 2), dtype)
    m = int(round(spp**0.5))
    if stratified and m * m == spp:
        cells = jnp.stack(jnp.meshgrid(jnp.arange(m), jnp.arange(m), indexing="ij"), -1).reshape(spp, 1, 1, 2)
        u = (cells.astype(dtype) + u) / m
    return u - 0.5


def ray_at(origin: Float[Array, "... 3"], direction: Float[Array, "... 3"], t: Float[Array, "..."]):
    """The point ``A + d t`` on a ray."""
    return origin + direction * t[..., None]


def camera_from_table(table: dict, *, dtype=jnp.float32) -> Camera:
    """A :class:`~jaxgfx.Camera` from a ``[camera]`` table of the scene format (the same keys and
    checks as :func:`jaxgfx.load_scene`; errors name the key path ``camera.KEY``)."""
    if not isinstance(table, dict):
        raise ValueError(f"table: expected a dict of [camera] keys, got {type(table).__name__}")
    return _camera(table, lambda x: jnp.asarray(np.asarray(x, np.float64), dtype))


def camera_from_matrix(
    matrix, *, kind: str = "camera_to_world", axes: str = "opengl", dtype=jnp.float32, **film,
) -> Camera:
    """A :class:`~jaxgfx.Camera` posed by a rigid 4x4 matrix (row-major, any array-like).

    Args:
      matrix: the camera's pose, ``kind = "camera_to_world"`` (columns: the camera axes and
        position in world space) or ``"world_to_camera"`` (its inverse: OpenCV and COLMAP
        extrinsics ``[R | t]``).
      axes: ``"opengl"`` (the camera looks down -z, y up) or ``"opencv"`` (z forward, y down).
      film: the other ``[camera]`` keys: ``fov_y``, or ``fx, fy, cx, cy`` (pixels, pixel centre
        ``(j, i)``), ``projection``, ``ortho_height``, ``near``, ``far``.

    The pose is stored as position, target (one unit ahead) and up, which reproduce its rotation
    up to rounding. Raises ``SceneError`` (a ``ValueError``) when the matrix is not rigid.
    """
    if kind not in ("camera_to_world", "world_to_camera"):
        raise ValueError(f"kind: expected 'camera_to_world' or 'world_to_camera', got {kind!r}")
    matrix = np.asarray(matrix, np.float64)
    if matrix.shape != (4, 4):
        raise ValueError(f"matrix: expected shape (4, 4), got {matrix.shape}")
    return camera_from_table({kind: matrix.tolist(), "axes": axes, **film}, dtype=dtype)
