"""The scene contract (SCENES.md): the pytree types and the loader."""

from ._load import SceneError as SceneError
from ._load import load_scene as load_scene
from ._load import scene_to_dict as scene_to_dict
from ._paths import float_paths as float_paths
from ._paths import get_path as get_path
from ._paths import parse_path as parse_path
from ._paths import set_path as set_path
from ._types import AmbientLight as AmbientLight
from ._types import Camera as Camera
from ._types import DirectionalLight as DirectionalLight
from ._types import Environment as Environment
from ._types import Material as Material
from ._types import Mesh as Mesh
from ._types import Plane as Plane
from ._types import PointLight as PointLight
from ._types import RenderSettings as RenderSettings
from ._types import Scene as Scene
from ._types import Sphere as Sphere
