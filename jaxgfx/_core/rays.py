"""Camera rays for every tracer (lecture notes 5.1): ``R(t) = A + (P - A) t``, A the aperture
(the camera position), P on the film one unit in front of it.

The direction is built in camera space and rotated (``x right + y up - back``): forming P and
subtracting A would cancel the low bits of P - A when the camera is far from the origin (at
|A| = 4.5e4, ulp = 4e-3 in float32).
"""

from __future__ import annotations

from typing import NamedTuple

from .vec import V3, safe_unit

__all__ = ["CameraBasis", "camera_basis", "camera_ray", "film_ndc"]


class CameraBasis(NamedTuple):
    eye: V3
    right: V3  # times the film half-width rx
    up: V3  # times the film half-height ry
    back: V3


def camera_basis(camera, width: int, height: int) -> CameraBasis:
    rx, ry = camera.half_extents(width / height)
    rot = camera.world_to_camera()[:3, :3]  # rows: right, up, back
    return CameraBasis(V3.of(camera.position), V3.of(rot[0]).scale(rx), V3.of(rot[1]).scale(ry), V3.of(rot[2]))


def film_ndc(row, col, u0, u1, width: int, height: int):
    """NDC ``(x, y)`` of film position ``(col + u0, row + u1)`` in pixel units: ``u = 0.5``
    is the pixel centre, ``x = 2(j + 0.5)/W - 1``, ``y = 1 - 2(i + 0.5)/H``."""
    return 2.0 * (col + u0) / width - 1.0, 1.0 - 2.0 * (row + u1) / height


def camera_ray(basis: CameraBasis, x, y) -> tuple[V3, V3]:
    """``(origin, unit direction)`` of the ray through NDC ``(x, y)`` (any same-shaped arrays)."""
    return basis.eye, safe_unit(basis.right.scale(x) + basis.up.scale(y) - basis.back)
