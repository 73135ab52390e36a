"""Exercise 03: rays through pixels (lecture notes 5.1).

A ray is R(t) = A + (P - A) t, t >= 0, with A the aperture (the camera position) and P a point
on the film. Pixel (i, j) (row i from the top, column j from the left) of an H x W image has its
centre at NDC x = 2 (j + 0.5) / W - 1, y = 1 - 2 (i + 0.5) / H. The film sits one unit in front
of the camera; in camera coordinates the centre's film point is (x rx, y ry, -1) with
ry = tan(fov_y / 2), rx = (W / H) ry.
"""

import functools

import jax
import jax.numpy as jnp


@functools.partial(jax.jit, static_argnames=("height", "width"))  # one program per image size
def pixel_centers(height, width):
    """NDC (x, y) of every pixel centre, shape (H, W, 2); row 0 is the top of the image.

    Args:
      height, width: image size (Python ints).
    """
    j = (jnp.arange(width) + 0.5) / width
    i = (jnp.arange(height) + 0.5) / height
    x = jnp.broadcast_to(2 * j - 1, (height, width))
    y = jnp.broadcast_to((1 - 2 * i)[:, None], (height, width))
    return jnp.stack([x, y], axis=-1)


def ray_point(a, p, t):
    """The point R(t) = A + (P - A) t on the ray from aperture ``a`` (3,) through ``p`` (3,)."""
    a = jnp.asarray(a)
    return a + (jnp.asarray(p) - a) * t


@functools.partial(jax.jit, static_argnames=("height", "width"))
def primary_rays(eye, target, up, fov_y_deg, height, width):
    """Origins and unit directions of the rays through every pixel centre.

    The camera frame: back = normalise(eye - target), right = normalise(up x back),
    true_up = back x right. The centre of pixel (i, j) is the world point
    P = eye + x rx right + y ry true_up - back with (x, y) from :func:`pixel_centers`.

    Returns:
      (origins, directions), each (H, W, 3); directions have unit length.
    """
    eye, target, up = (jnp.asarray(v, jnp.result_type(float)) for v in (eye, target, up))
    back = eye - target
    back = back / jnp.linalg.norm(back)
    right = jnp.cross(up, back)
    right = right / jnp.linalg.norm(right)
    true_up = jnp.cross(back, right)
    ry = jnp.tan(jnp.deg2rad(jnp.asarray(fov_y_deg, eye.dtype)) / 2)
    rx = ry * width / height
    ndc = pixel_centers(height, width).astype(eye.dtype)
    p = (eye + ndc[..., 0:1] * rx * right + ndc[..., 1:2] * ry * true_up - back)
    d = p - eye
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    return jnp.broadcast_to(eye, d.shape), d


def ray_sphere(origin, direction, center, radius):
    """Distance t >= 0 along a unit-direction ray to its first hit of a sphere, +inf on a miss.

    Solve |o + t d - c|^2 = r^2: with oc = o - c, b = d . oc, c' = |oc|^2 - r^2 the roots are
    t = -b -+ sqrt(b^2 - c'). Take the smaller root if it is >= 0, else the larger (the ray starts
    inside), else miss. A tangent (grazing) ray has b^2 - c' = 0 and hits at one point; a
    discriminant below 0 is a miss, never a NaN.
    """
    o, d, c = (jnp.asarray(v) for v in (origin, direction, center))
    oc = o - c
    b = jnp.dot(d, oc)
    cc = jnp.dot(oc, oc) - radius * radius
    disc = b * b - cc
    hit = disc >= 0
    # double where: sqrt of a negative number (and its gradient) never appears.
    root = jnp.sqrt(jnp.where(hit, disc, 0.0))
    t0, t1 = -b - root, -b + root
    t = jnp.where(t0 >= 0, t0, t1)
    return jnp.where(hit & (t >= 0), t, jnp.inf)
