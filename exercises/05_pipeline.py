"""Exercise 05: the rasterization pipeline's geometry stages (lecture notes 3, 3.2).

    vertex (object space) --model--> world --view--> camera --projection--> clip space
    clip (x, y, z, w) --divide by w--> NDC in [-1, 1]^3 --viewport--> window (column, row, depth)

Matrices act on column vectors from the left, so the whole chain is ONE matrix,
MVP = projection @ view @ model (the model matrix is applied first). A batch of points stored as
rows, V of shape (N, 4), is transformed as V @ MVP.T. The viewport maps NDC to window
coordinates x_w = (x + 1) W / 2, y_w = (1 - y) H / 2 (row 0 at the top), depth (z + 1) / 2, so
that the centre of pixel (i, j) is window (j + 0.5, i + 0.5).

Graded tests (8.5 points; run ``jaxgfx grade`` to check your work):

- ``mvp``: mvp.values (1.5)
- ``to_clip``: to_clip.values (1)
- ``perspective_divide``: perspective_divide.values (1.5)
- ``ndc_to_window``: ndc_to_window.values (1.5)
- ``project``: project.values (2), project.jit (0.5), project.pure (0.5)
"""

import jax.numpy as jnp  # noqa: F401 (for your solution)


def mvp(model, view, projection):
    """The combined (4, 4) matrix that applies ``model``, then ``view``, then ``projection``."""
    raise NotImplementedError('mvp: not implemented yet (see the docstring above)')


def to_clip(mvp_matrix, vertices):
    """Clip-space positions (N, 4) of object-space ``vertices`` (N, 3) (append w = 1, multiply)."""
    raise NotImplementedError('to_clip: not implemented yet (see the docstring above)')


def perspective_divide(clip):
    """NDC (N, 3) from clip coordinates (N, 4): (x / w, y / w, z / w)."""
    raise NotImplementedError('perspective_divide: not implemented yet (see the docstring above)')


def ndc_to_window(ndc, width, height):
    """Window coordinates (N, 3): (x_w, y_w, depth) = ((x + 1) W / 2, (1 - y) H / 2, (z + 1) / 2)."""
    raise NotImplementedError('ndc_to_window: not implemented yet (see the docstring above)')


def project(vertices, model, view, projection, width, height):
    """The whole chain: object-space ``vertices`` (N, 3) to window coordinates (N, 3)."""
    raise NotImplementedError('project: not implemented yet (see the docstring above)')
