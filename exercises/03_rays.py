"""Exercise 03: rays through pixels (lecture notes 5.1).

A ray is R(t) = A + (P - A) t, t >= 0, with A the aperture (the camera position) and P a point
on the film. Pixel (i, j) (row i from the top, column j from the left) of an H x W image has its
centre at NDC x = 2 (j + 0.5) / W - 1, y = 1 - 2 (i + 0.5) / H. The film sits one unit in front
of the camera; in camera coordinates the centre's film point is (x rx, y ry, -1) with
ry = tan(fov_y / 2), rx = (W / H) ry.

Graded tests (10 points; run ``jaxgfx grade`` to check your work):

- ``pixel_centers``: pixel_centers.values (2), pixel_centers.jit (0.5)
- ``ray_point``: ray_point.values (1), ray_point.vmap (0.5)
- ``primary_rays``: primary_rays.values (2)
- ``ray_sphere``: ray_sphere.values (2), ray_sphere.inside (1), ray_sphere.grazing (1)
"""

import functools  # noqa: F401 (for your solution)

import jax  # noqa: F401 (for your solution)
import jax.numpy as jnp  # noqa: F401 (for your solution)


def pixel_centers(height, width):
    """NDC (x, y) of every pixel centre, shape (H, W, 2); row 0 is the top of the image.

    Args:
      height, width: image size (Python ints).
    """
    raise NotImplementedError('pixel_centers: not implemented yet (see the docstring above)')


def ray_point(a, p, t):
    """The point R(t) = A + (P - A) t on the ray from aperture ``a`` (3,) through ``p`` (3,)."""
    raise NotImplementedError('ray_point: not implemented yet (see the docstring above)')


def primary_rays(eye, target, up, fov_y_deg, height, width):
    """Origins and unit directions of the rays through every pixel centre.

    The camera frame: back = normalise(eye - target), right = normalise(up x back),
    true_up = back x right. The centre of pixel (i, j) is the world point
    P = eye + x rx right + y ry true_up - back with (x, y) from :func:`pixel_centers`.

    Returns:
      (origins, directions), each (H, W, 3); directions have unit length.
    """
    raise NotImplementedError('primary_rays: not implemented yet (see the docstring above)')


def ray_sphere(origin, direction, center, radius):
    """Distance t >= 0 along a unit-direction ray to its first hit of a sphere, +inf on a miss.

    Solve |o + t d - c|^2 = r^2: with oc = o - c, b = d . oc, c' = |oc|^2 - r^2 the roots are
    t = -b -+ sqrt(b^2 - c'). Take the smaller root if it is >= 0, else the larger (the ray starts
    inside), else miss. A tangent (grazing) ray has b^2 - c' = 0 and hits at one point; a
    discriminant below 0 is a miss, never a NaN.
    """
    raise NotImplementedError('ray_sphere: not implemented yet (see the docstring above)')
