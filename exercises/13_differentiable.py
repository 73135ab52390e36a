"""Exercise 13: a differentiable renderer, and fitting a colour by gradient descent.

A tiny renderer: every pixel has a unit surface normal n (a zero vector where the pixel sees
the background), a distant light shines from the unit direction l (pointing from the surface to
the light), and the surface is Lambertian with an unknown albedo colour rho:

    image[i, j] = rho * max(0, n[i, j] . l)            (background pixels: 0)

Given a target image, the mean squared error loss(rho) = mean over pixels and channels of
(image - target)^2 is a smooth function of rho, and jax.grad gives its gradient. Gradient descent
rho <- rho - learning_rate * grad loss(rho), started at (0.5, 0.5, 0.5), recovers the albedo.

Graded tests (9 points; run ``jaxgfx grade`` to check your work):

- ``shade``: shade.image (2), shade.jit (0.5)
- ``image_loss``: image_loss.values (1), image_loss.grad (2), image_loss.check_grads (1)
- ``fit_albedo``: fit_albedo.recovers (2.5)
"""

import jax  # noqa: F401 (for your solution)
import jax.numpy as jnp  # noqa: F401 (for your solution)


def shade(albedo, normals, light_dir):
    """Render: ``albedo`` (3,), ``normals`` (H, W, 3), ``light_dir`` (3,) unit -> image (H, W, 3)."""
    raise NotImplementedError('shade: not implemented yet (see the docstring above)')


def image_loss(albedo, target, normals, light_dir):
    """Mean squared error between ``shade(albedo, normals, light_dir)`` and ``target`` (H, W, 3)."""
    raise NotImplementedError('image_loss: not implemented yet (see the docstring above)')


def fit_albedo(target, normals, light_dir, *, steps, learning_rate):
    """Fit the albedo (3,) that reproduces ``target`` by ``steps`` steps of gradient descent on
    :func:`image_loss`, starting from (0.5, 0.5, 0.5)."""
    raise NotImplementedError('fit_albedo: not implemented yet (see the docstring above)')
