"""The hard rasterizer: clip space to a G-buffer, and the scene pipeline built on it.

- :func:`rasterize` (``_rasterize``): OpenGL's rules for any clip-space input (clipped to
  ``-w <= z <= w`` before the divide, the nearest NDC depth wins), top-left coverage, binned
  z-buffer, perspective-correct barycentrics; returns :class:`Fragments` (``_fragments``).
- :func:`interpolate`: vertex attributes at the fragments.
- :func:`antialias` (``_antialias``): analytic coverage at silhouette edges (Laine et al.
  2020), the hard rasterizer's gradients with respect to where silhouettes lie.
- :func:`render_raster` (``_pipeline``): ``method = "raster"`` for a scene.
- :func:`outcodes`, :func:`face_survivors`: the trivial reject in clip space.

Stages live in their own modules: ``_clip`` (near-plane clipping of polygons, used by the soft
rasterizer), ``_coverage`` (edge functions, top-left rule, homogeneous coverage with the near
and far planes), ``_bins`` (pair binning).
"""

from ._antialias import antialias as antialias
from ._antialias import edge_neighbours as edge_neighbours
from ._antialias import edge_opposites as edge_opposites
from ._bins import sweep as sweep
from ._clip import clip_near as clip_near
from ._clip import near_polygon as near_polygon
from ._fragments import Fragments as Fragments
from ._fragments import interpolate as interpolate
from ._pipeline import render_raster as render_raster
from ._pipeline import shade_fragments as shade_fragments
from ._pipeline import vertex_stage as vertex_stage
from ._pipeline import view_projection as view_projection
from ._rasterize import face_survivors as face_survivors
from ._rasterize import outcodes as outcodes
from ._rasterize import overdraw as overdraw
from ._rasterize import perspective_barycentrics as perspective_barycentrics
from ._rasterize import rasterize as rasterize

__all__ = [
    "Fragments",
    "antialias",
    "clip_near",
    "edge_neighbours",
    "edge_opposites",
    "face_survivors",
    "interpolate",
    "near_polygon",
    "outcodes",
    "overdraw",
    "perspective_barycentrics",
    "rasterize",
    "render_raster",
    "shade_fragments",
    "sweep",
    "vertex_stage",
    "view_projection",
]
