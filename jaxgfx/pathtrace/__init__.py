"""Path tracing: a Monte Carlo estimator of the rendering equation (Kajiya 1986; exam answers 2).

    L(P, wo) = Le(P, wo) + integral over the sphere of  L_in(P, wi) f_s(P, wi, wo) (wi . n) dwi
               [A]                                      [B]          [C]             [D]

Per pixel and sample, one path is followed *depth first*: at each hit the emitted radiance (A)
is added, and the integral is estimated with one direction ``wi`` drawn from a density ``pdf``:
``L_in f cos / pdf``, where ``L_in`` (B) is itself estimated by continuing the path. So a path's
value is a sum over its vertices of ``Le`` times the *throughput*, the product of ``f cos / pdf``
(C and D over the sampling density) along the way.

Physical reading of the scene keys (SCENES.md): ``diffuse`` is a Lambertian albedo (BRDF
``Cd / pi``), ``specular`` and ``shininess`` a normalised Phong lobe ``Cs (f+2)/(2 pi)
max(0, wr . wi)^f``, ``mirror`` a perfect mirror, ``transmission`` a smooth dielectric with
index ``ior`` (exact Fresnel), ``emission`` emitted radiance (an object with emission is an area
light), point lights have radiant intensity ``color`` (W/sr, always inverse-square here),
directional lights irradiance ``color``, the environment a constant radiance; ``ambient`` is
ignored. Surfaces are two-sided, emission too.

Estimators (``render.estimator``), all unbiased:

* ``"uniform"``, ``"cosine"``: directions from the uniform / cosine-weighted hemisphere; area
  lights count only when a path happens to hit them.
* ``"brdf"``: directions from the BRDF's own lobes (cosine for the diffuse part, the Phong lobe
  for the specular part), chosen in proportion to their albedos.
* ``"nee"``: next-event estimation: at every vertex one light is sampled directly (a shadow ray);
  hits on those lights by BRDF-sampled rays are then not counted again.
* ``"mis"`` (default): both, weighted by the power heuristic (Veach and Guibas 1995).

Point and directional lights are delta lights that no ray can hit; every estimator samples them
with next-event estimation. Spheres are sampled by the cone of directions they subtend (by area
from inside or on them), bounded planes by area (Shirley et al. 1996), meshes by area (a triangle
chosen from a CDF over the triangle areas, then a uniform point on it). Infinite planes with
emission are found by BRDF sampling only. Meshes are intersected through the scene's BVH and
shaded with their shading normals (``world.triangle_normals``, interpolated with the hit's
barycentrics); offsets and light densities use the geometric face normal.

``max_depth`` counts path segments as Mitsuba 3 does: 1 = emitters seen directly, 2 = direct
lighting, ...; ``-1`` = no limit: Russian roulette (Arvo and Kirk 1990) ends paths, with survival
probability ``min(1, max throughput)`` from the third bounce on. With that rule the re-weighted
throughput never exceeds 1, so even a closed room of albedo 0.99 keeps a finite variance (a cap
below the albedo, such as pbrt's 0.95, gives such a room infinite variance).

How the work is laid out (what made it fast on a CPU; see docs/pathtrace.md for the numbers):

* The per-ray kernels (camera rays, intersection, offsets, BSDF, lights) are those of the
  renderer core, :mod:`jaxgfx._core`, shared with the Whitted and distribution tracers: written
  for one ray with vectors as *triples of scalars* (:class:`V3`), so that every quantity becomes
  one flat array over rays (structure of arrays), which XLA fuses into long vector loops.
* The scene's object list is static: intersection loops over the spheres and planes in Python
  (unrolled), and a hit's material is chosen by a chain of selects, not a gather.
* Random numbers come from a counter-based integer hash (:mod:`jaxgfx.sampling`), not threefry.
* :func:`render_progressive` keeps one *lane* per pixel busy: when a lane's path ends it starts
  its pixel's next sample in the same loop iteration (path regeneration), so no lane idles while
  others finish long paths; :func:`render_pathtrace` renders with it too. Its derivatives (and
  :func:`render_pathtrace_scan`) trace ``chunk`` samples of every pixel in a fixed-length
  ``lax.scan`` over bounces instead, which is differentiable in both modes with a fixed key
  (unbounded depth uses the lanes only: a ``while_loop`` has a jvp but no transpose, so it is
  forward-differentiable only).

The package by job: ``_plan`` (the static plan), ``_kernel`` (the vertex step on the core),
``_scan`` and ``_queue`` (the two layouts), ``_render`` (entry points, derivatives, progressive
batches, sharding).

Randomness and sums are defined per sample, so every layout gives the same image: sample ``s``
of pixel ``p`` draws its numbers from a hash of the key's data, ``s`` and ``p``; a pixel's
samples are summed in sample order, in groups of ``chunk`` (``acc = acc + (x_0 + ... +
x_{c-1})``).
"""

from __future__ import annotations

from .._core.vec import V3 as V3
from ._plan import MAX_UNBOUNDED_DEPTH as MAX_UNBOUNDED_DEPTH
from ._plan import QUEUE_LANES as QUEUE_LANES
from ._plan import RAYS_PER_WAVEFRONT as RAYS_PER_WAVEFRONT
from ._plan import RR_START as RR_START
from ._plan import Plan as Plan
from ._plan import plan as plan
from ._render import rel_stderr_text as rel_stderr_text
from ._render import render_pathtrace as render_pathtrace
from ._render import render_pathtrace_scan as render_pathtrace_scan
from ._render import render_pathtrace_sharded as render_pathtrace_sharded
from ._render import render_progressive as render_progressive
from ._scan import radiance_samples as radiance_samples

__all__ = [
    "render_pathtrace",
    "render_progressive",
    "rel_stderr_text",
    "render_pathtrace_sharded",
    "render_pathtrace_scan",
    "radiance_samples",
    "plan",
    "Plan",
    "V3",
    "RR_START",
    "RAYS_PER_WAVEFRONT",
    "QUEUE_LANES",
    "MAX_UNBOUNDED_DEPTH",
]
