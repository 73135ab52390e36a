"""Exercise 05: the rasterization pipeline's geometry stages (lecture notes 3, 3.2).

    vertex (object space) --model--> world --view--> camera --projection--> clip space
    clip (x, y, z, w) --divide by w--> NDC in [-1, 1]^3 --viewport--> window (column, row, depth)

Matrices act on column vectors from the left, so the whole chain is ONE matrix,
MVP = projection @ view @ model (the model matrix is applied first). A batch of points stored as
rows, V of shape (N, 4), is transformed as V @ MVP.T. The viewport maps NDC to window
coordinates x_w = (x + 1) W / 2, y_w = (1 - y) H / 2 (row 0 at the top), depth (z + 1) / 2, so
that the centre of pixel (i, j) is window (j + 0.5, i + 0.5).
"""

import jax.numpy as jnp


def mvp(model, view, projection):
    """The combined (4, 4) matrix that applies ``model``, then ``view``, then ``projection``."""
    return jnp.asarray(projection) @ jnp.asarray(view) @ jnp.asarray(model)


def to_clip(mvp_matrix, vertices):
    """Clip-space positions (N, 4) of object-space ``vertices`` (N, 3) (append w = 1, multiply)."""
    v = jnp.asarray(vertices)
    vh = jnp.concatenate([v, jnp.ones((v.shape[0], 1), v.dtype)], axis=1)
    return vh @ jnp.asarray(mvp_matrix).T


def perspective_divide(clip):
    """NDC (N, 3) from clip coordinates (N, 4): (x / w, y / w, z / w)."""
    c = jnp.asarray(clip)
    return c[:, :3] / c[:, 3:4]


def ndc_to_window(ndc, width, height):
    """Window coordinates (N, 3): (x_w, y_w, depth) = ((x + 1) W / 2, (1 - y) H / 2, (z + 1) / 2)."""
    p = jnp.asarray(ndc)
    return jnp.stack([(p[:, 0] + 1) * width / 2, (1 - p[:, 1]) * height / 2, (p[:, 2] + 1) / 2], axis=1)


def project(vertices, model, view, projection, width, height):
    """The whole chain: object-space ``vertices`` (N, 3) to window coordinates (N, 3)."""
    return ndc_to_window(perspective_divide(to_clip(mvp(model, view, projection), vertices)), width, height)
