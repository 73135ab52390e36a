"""jaxgfx: a JAX course kit and library for computer graphics.

Everything renders with pure JAX functions: ``jax.grad`` flows from an image loss to materials,
lights, camera and (soft raster) geometry. See ``docs/`` for the conventions and theory pages.
"""

from . import scenes as scenes
from ._safe import safe_acos as safe_acos
from ._safe import safe_div as safe_div
from ._safe import safe_log as safe_log
from ._safe import safe_norm as safe_norm
from ._safe import safe_normalize as safe_normalize
from ._safe import safe_pow as safe_pow
from ._safe import safe_sqrt as safe_sqrt
from .camera import camera_rays as camera_rays
from .camera import pixel_centers_ndc as pixel_centers_ndc
from .render import render as render
from .render import render_views as render_views
from .scene import AmbientLight as AmbientLight
from .scene import Camera as Camera
from .scene import DirectionalLight as DirectionalLight
from .scene import Material as Material
from .scene import Mesh as Mesh
from .scene import Plane as Plane
from .scene import PointLight as PointLight
from .scene import Scene as Scene
from .scene import SceneError as SceneError
from .scene import Sphere as Sphere
from .scene import load_scene as load_scene
from .scene import scene_to_dict as scene_to_dict
from .shading import material_preset as material_preset
from .shading import phong as phong
from .shading import reflect as reflect
from .shading import refract as refract
from .transforms import compose as compose
from .transforms import describe_matrix as describe_matrix
from .transforms import from_homogeneous as from_homogeneous
from .transforms import local_to_world as local_to_world
from .transforms import local_to_world_affine as local_to_world_affine
from .transforms import look_at as look_at
from .transforms import orthographic as orthographic
from .transforms import perspective as perspective
from .transforms import perspective_fov as perspective_fov
from .transforms import pinhole as pinhole
from .transforms import rotate_axis as rotate_axis
from .transforms import rotate_x as rotate_x
from .transforms import rotate_y as rotate_y
from .transforms import rotate_z as rotate_z
from .transforms import scale as scale
from .transforms import shear as shear
from .transforms import to_homogeneous as to_homogeneous
from .transforms import transform_normals as transform_normals
from .transforms import transform_points as transform_points
from .transforms import transform_vectors as transform_vectors
from .transforms import translate as translate
from .transforms import viewport as viewport

# The one place the version is written: pyproject.toml reads it from here (tool.setuptools.dynamic).
__version__ = "0.1.0"

# Submodules that load on first attribute access (``jaxgfx.io.read_image``).
_LAZY_MODULES = ("io",)


_LAZY = {
    "rasterize": ("raster", "rasterize"),
    "interpolate": ("raster", "interpolate"),
    "Fragments": ("raster", "Fragments"),
    "overdraw": ("raster", "overdraw"),
    "scene_triangles": ("tessellate", "scene_triangles"),
    "shadow_visibility": ("shadows", "shadow_visibility"),
    "depth_pass": ("shadows", "depth_pass"),
    "shadow_maps": ("shadows", "shadow_maps"),
    "maps_visibility": ("shadows", "maps_visibility"),
    "soft_silhouette": ("soft", "soft_silhouette"),
    "loop_subdivide": ("geometry", "loop_subdivide"),
    "cardinal_spline": ("geometry", "cardinal_spline"),
    "cardinal_spline_derivative": ("geometry", "cardinal_spline_derivative"),
    "icosphere": ("geometry", "icosphere"),
    "vertex_normals": ("geometry", "vertex_normals"),
    "read_obj": ("geometry", "read_obj"),
    "write_obj": ("geometry", "write_obj"),
    "fit": ("fit", "fit"),
    "FitResult": ("fit", "FitResult"),
    "FitError": ("fit", "FitError"),
    "grade": ("grading", "grade"),
}


def __getattr__(name: str):
    # Parts that import heavier modules load on first use (keeps `import jaxgfx` fast).
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        value = getattr(importlib.import_module(f".{mod}", __name__), attr)
        # Cache it: importing submodule `fit` rebinds `jaxgfx.fit` to the module otherwise.
        globals()[name] = value
        return value
    if name in _LAZY_MODULES:
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'jaxgfx' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_LAZY_MODULES))
