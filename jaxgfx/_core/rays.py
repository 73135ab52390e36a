"""Camera rays for every tracer (lecture notes 5.1): ``R(t) = A + (P - A) t``, A the aperture
(the camera position), P on the film one unit in front of it.

The direction is built in camera space and rotated (``x right + y up - back``): forming P and
subtracting A would cancel the low bits of P - A when the camera is far from the origin (at
|A| = 4.5e4, ulp = 4e-3 in float32). An orthographic camera's rays start on its film plane
(through the camera position, normal to the view axis) and all run along the view axis.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .vec import V3, safe_unit

__all__ = ["CameraBasis", "camera_basis", "camera_ray", "film_ndc"]


class CameraBasis(eqx.Module):
    """A camera's film in world space, for :func:`camera_ray`.

    ``right`` and ``up`` are the camera axes times the film half-extents ``ax, ay`` of
    :meth:`jaxgfx.Camera.film_window`; ``offset`` is the film's centre off the view axis
    (``bx right + by up`` in world units, ``None`` for a centred film, which adds nothing). An
    orthographic camera (static) moves the ray's origin over the film instead of its direction.
    """

    eye: V3
    right: V3  # times the film half-width ax
    up: V3  # times the film half-height ay
    back: V3
    offset: V3 | None = None
    orthographic: bool = eqx.field(static=True, default=False)


def camera_basis(camera, width: int, height: int) -> CameraBasis:
    ax, bx, ay, by = camera.film_window(width, height)
    rot = camera.world_to_camera()[:3, :3]  # rows: right, up, back
    right, up = V3.of(rot[0]), V3.of(rot[1])
    offset = None if camera.centred else right.scale(bx) + up.scale(by)
    return CameraBasis(V3.of(camera.position), right.scale(ax), up.scale(ay), V3.of(rot[2]),
                       offset, camera.orthographic)


def film_ndc(row, col, u0, u1, width: int, height: int):
    """NDC ``(x, y)`` of film position ``(col + u0, row + u1)`` in pixel units: ``u = 0.5``
    is the pixel centre, ``x = 2(j + 0.5)/W - 1``, ``y = 1 - 2(i + 0.5)/H``."""
    return 2.0 * (col + u0) / width - 1.0, 1.0 - 2.0 * (row + u1) / height


def camera_ray(basis: CameraBasis, x, y) -> tuple[V3, V3]:
    """``(origin, unit direction)`` of the ray through NDC ``(x, y)`` (any same-shaped arrays).

    Perspective: from the eye through the film point at unit distance. Orthographic: from the
    film point in the camera's plane, along the view axis (every ray parallel)."""
    film = basis.right.scale(x) + basis.up.scale(y)
    if basis.offset is not None:
        film = film + basis.offset
    if basis.orthographic:
        one = jnp.ones_like(film.x)
        return basis.eye + film, (-basis.back).scale(one)
    return basis.eye, safe_unit(film - basis.back)
