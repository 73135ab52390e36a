"""Exercise 08: radiometry for a point light (lecture notes 4).

- Radiant intensity I = dPhi / domega (W/sr). An isotropic point light of power Phi spreads it
  over the 4 pi steradians of the sphere: I = Phi / (4 pi).
- Irradiance E = dPhi / dA (W/m^2) on a surface at distance d whose normal makes the angle theta
  with the direction to the light: E = I cos(theta) / d^2 (a small patch dA subtends the solid
  angle dA cos(theta) / d^2), and 0 when the light is behind the surface (cos(theta) <= 0).
- A Lambertian (ideal diffuse) surface reflects equally in all directions: its BRDF is a constant,
  f = rho / pi for albedo rho, because the integral of f cos(theta) over the hemisphere, which
  is the fraction of light reflected, is f pi = rho.
- Reflected radiance from one point light: L_o = f E (the lighting equation with a single
  incoming direction).
"""

import jax.numpy as jnp


def radiant_intensity(power):
    """Radiant intensity (W/sr) of an isotropic point light of total ``power`` (W)."""
    return jnp.asarray(power, jnp.result_type(float)) / (4 * jnp.pi)


def irradiance(intensity, light_pos, p, n):
    """Irradiance E = I max(0, cos theta) / d^2 at the point ``p`` with normal ``n`` (need not be
    unit length) from a point light of intensity ``intensity`` (scalar or (3,)) at ``light_pos``."""
    to_light = jnp.asarray(light_pos) - jnp.asarray(p)
    d2 = jnp.dot(to_light, to_light)
    n = jnp.asarray(n)
    cos = jnp.dot(n, to_light) / (jnp.linalg.norm(n) * jnp.sqrt(d2))
    return jnp.asarray(intensity) * jnp.maximum(cos, 0.0) / d2


def lambertian_brdf(albedo):
    """The Lambertian BRDF rho / pi (1/sr) for albedo ``rho`` (scalar or (3,))."""
    return jnp.asarray(albedo, jnp.result_type(float)) / jnp.pi


def reflected_radiance(albedo, intensity, light_pos, p, n):
    """Radiance a Lambertian surface reflects (in any direction) under one point light: f E."""
    return lambertian_brdf(albedo) * irradiance(intensity, light_pos, p, n)
