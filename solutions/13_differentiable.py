"""Exercise 13: a differentiable renderer, and fitting a colour by gradient descent.

A tiny renderer: every pixel has a unit surface normal n (a zero vector where the pixel sees
the background), a distant light shines from the unit direction l (pointing from the surface to
the light), and the surface is Lambertian with an unknown albedo colour rho:

    image[i, j] = rho * max(0, n[i, j] . l)            (background pixels: 0)

Given a target image, the mean squared error loss(rho) = mean over pixels and channels of
(image - target)^2 is a smooth function of rho, and jax.grad gives its gradient. Gradient descent
rho <- rho - learning_rate * grad loss(rho), started at (0.5, 0.5, 0.5), recovers the albedo.
"""

import jax
import jax.numpy as jnp


def shade(albedo, normals, light_dir):
    """Render: ``albedo`` (3,), ``normals`` (H, W, 3), ``light_dir`` (3,) unit -> image (H, W, 3)."""
    cos = jnp.maximum(jnp.sum(jnp.asarray(normals) * jnp.asarray(light_dir), axis=-1), 0.0)
    return cos[..., None] * jnp.asarray(albedo)


def image_loss(albedo, target, normals, light_dir):
    """Mean squared error between ``shade(albedo, normals, light_dir)`` and ``target`` (H, W, 3)."""
    diff = shade(albedo, normals, light_dir) - jnp.asarray(target)
    return jnp.mean(diff * diff)


def fit_albedo(target, normals, light_dir, *, steps, learning_rate):
    """Fit the albedo (3,) that reproduces ``target`` by ``steps`` steps of gradient descent on
    :func:`image_loss`, starting from (0.5, 0.5, 0.5)."""
    grad = jax.grad(image_loss)
    rho = jnp.full(3, 0.5, jnp.asarray(target).dtype)

    def step(_, rho):
        return rho - learning_rate * grad(rho, target, normals, light_dir)

    return jax.lax.fori_loop(0, steps, step, rho)
