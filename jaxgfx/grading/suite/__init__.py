"""The test suite: one builder per exercise module, in course order.

``MODULES[name](rng, hidden=..., seed=...)`` returns that module's :class:`~._case.Case` list.
Add an exercise by writing ``solutions/NN_topic.py``, a builder ``sNN_topic.py`` here, listing it
below, and running ``jaxgfx grade --build-references`` (docs/instructor-guide.md).
"""

from __future__ import annotations

from . import (
    s01_transforms,
    s02_camera,
    s03_rays,
    s04_rasterization,
    s05_pipeline,
    s06_phong,
    s07_materials,
    s08_optics,
    s09_shadow_maps,
    s10_rendering_equation,
    s11_loop,
    s12_splines,
    s13_differentiable,
)
from ._case import Case as Case

BUILDERS = {m.MODULE: m for m in (
    s01_transforms, s02_camera, s03_rays, s04_rasterization, s05_pipeline, s06_phong, s07_materials,
    s08_optics, s09_shadow_maps, s10_rendering_equation, s11_loop, s12_splines, s13_differentiable,
)}
MODULES = {name: m.build for name, m in BUILDERS.items()}


def reference_of(module: str) -> str:
    """What the expected outputs of an exercise module are computed with."""
    return getattr(BUILDERS[module], "REFERENCE", "")


__all__ = ["MODULES", "BUILDERS", "Case", "reference_of"]
