"""The static plan of a path-traced render: what its compiled program looks like."""

from __future__ import annotations

from dataclasses import dataclass

from .. import sampling as S
from .._core.layout import Layout, layout_fields
from ..scene._types import ESTIMATORS, Scene

__all__ = ["Plan", "plan", "RR_START", "RAYS_PER_WAVEFRONT", "QUEUE_LANES", "BVH_QUEUE_LANES", "MAX_UNBOUNDED_DEPTH",
           "MAX_QUEUE_ITEMS", "largest_divisor_at_most"]

RR_START = 3  # Russian roulette from the 3rd bounce on (max_depth = -1 only)
RAYS_PER_WAVEFRONT = 1 << 15  # samples x pixels per scan wavefront; sets the chunk size
QUEUE_LANES = 1 << 13  # lanes of the work queue (docs/pathtrace.md, "How it is laid out")
# With a BVH every step of the queue walks it twice (closest hit, shadow ray), each walk a loop
# over the lanes' rays whose last steps keep few lanes busy: more lanes make that tail a smaller
# share (docs/pathtrace.md, "How it is laid out").
BVH_QUEUE_LANES = 1 << 15
MAX_UNBOUNDED_DEPTH = 1 << 20  # safety net for max_depth = -1; P(reaching it) is negligible
MAX_QUEUE_ITEMS = 1 << 21  # per queue run (the per-sample buffer: 24 MiB in float32)


@dataclass(frozen=True)
class Plan(Layout):
    """Compile-time facts about a render, derived from the scene's static fields only: the
    scene's :class:`~jaxgfx._core.layout.Layout` and the render settings.

    ``nee_lights`` lists what next-event estimation samples: ``("light", i)`` indexes
    ``scene.lights``; ``("sphere", k)``, ``("plane", k)``, ``("mesh", j)`` are emitters of the
    layout.
    """

    height: int = 0
    width: int = 0
    spp: int = 1
    chunk: int = 1  # samples per group of the canonical sum; divides spp
    max_depth: int = 1  # -1: unbounded
    estimator: str = "mis"
    sampler: str = "independent"
    nee_lights: tuple = ()

    @property
    def n_chunks(self) -> int:
        return self.spp // self.chunk


def largest_divisor_at_most(n: int, limit: int) -> int:
    best = 1
    for c in range(1, min(n, max(limit, 1)) + 1):
        if n % c == 0:
            best = c
    return best


def plan(scene: Scene, *, chunk: int | None = None) -> Plan:
    """The static plan of ``scene`` (raises ``ValueError`` for settings it cannot render)."""
    if not isinstance(scene, Scene):
        raise TypeError(f"pathtrace: expected a Scene from jaxgfx.load_scene, got {type(scene).__name__}")
    r = scene.render
    if r.estimator not in ESTIMATORS:
        raise ValueError(f"render.estimator: expected one of {ESTIMATORS}, got {r.estimator!r}")
    if r.sampler not in S.SAMPLERS:
        raise ValueError(f"render.sampler: expected one of {S.SAMPLERS}, got {r.sampler!r}")
    if r.spp < 1:
        raise ValueError(f"render.spp: expected >= 1, got {r.spp}")
    if r.max_depth == 0 or r.max_depth < -1:
        raise ValueError(f"render.max_depth: expected >= 1, or -1 for no limit; got {r.max_depth}")
    pixels = r.height * r.width
    if chunk is None:
        chunk = largest_divisor_at_most(r.spp, RAYS_PER_WAVEFRONT // pixels)
    elif not isinstance(chunk, int) or chunk < 1 or r.spp % chunk:
        raise ValueError(f"chunk: expected a divisor of render.spp = {r.spp}, got {chunk!r}")
    fields = layout_fields(scene)
    lights: list = [("light", i) for i, lt in enumerate(scene.lights) if lt.in_pathtrace]
    if r.estimator in ("nee", "mis"):
        lights += list(fields["emitters"])
    return Plan(**fields, height=r.height, width=r.width, spp=r.spp, chunk=chunk, max_depth=r.max_depth,
                estimator=r.estimator, sampler=r.sampler, nee_lights=tuple(lights))
