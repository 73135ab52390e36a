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

Graded tests (9 points; run ``jaxgfx grade`` to check your work):

- ``radiant_intensity``: radiant_intensity.values (1)
- ``irradiance``: irradiance.values (2.5), irradiance.tilt (1), irradiance.grazing (1), irradiance.grad (1)
- ``lambertian_brdf``: lambertian_brdf.values (1)
- ``reflected_radiance``: reflected_radiance.values (1.5)
"""

import jax.numpy as jnp  # noqa: F401 (for your solution)


def radiant_intensity(power):
    """Radiant intensity (W/sr) of an isotropic point light of total ``power`` (W)."""
    raise NotImplementedError('radiant_intensity: not implemented yet (see the docstring above)')


def irradiance(intensity, light_pos, p, n):
    """Irradiance E = I max(0, cos theta) / d^2 at the point ``p`` with normal ``n`` (need not be
    unit length) from a point light of intensity ``intensity`` (scalar or (3,)) at ``light_pos``."""
    raise NotImplementedError('irradiance: not implemented yet (see the docstring above)')


def lambertian_brdf(albedo):
    """The Lambertian BRDF rho / pi (1/sr) for albedo ``rho`` (scalar or (3,))."""
    raise NotImplementedError('lambertian_brdf: not implemented yet (see the docstring above)')


def reflected_radiance(albedo, intensity, light_pos, p, n):
    """Radiance a Lambertian surface reflects (in any direction) under one point light: f E."""
    raise NotImplementedError('reflected_radiance: not implemented yet (see the docstring above)')
