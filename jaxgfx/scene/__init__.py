"""The scene contract (SCENES.md): the pytree types and the loader."""

from ._load import SceneError as SceneError
from ._load import load_scene as load_scene
from ._load import scene_to_dict as scene_to_dict
from ._paths import float_paths as float_paths
from ._paths import get_path as get_path
from ._paths import parse_path as parse_path
from ._paths import set_path as set_path
from ._types import (
    AmbientLight as AmbientLight,
    Camera as Camera,
    DirectionalLight as DirectionalLight,
    Environment as Environment,
    Material as Material,
    Mesh as Mesh,
    Plane as Plane,
    PointLight as PointLight,
    RenderSettings as RenderSettings,
    Scene as Scene,
    Sphere as Sphere,
)
