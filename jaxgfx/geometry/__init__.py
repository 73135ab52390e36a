"""Geometry: Loop subdivision, cardinal cubic splines, triangle meshes and OBJ files."""

from .mesh import MeshReport as MeshReport
from .mesh import cube as cube
from .mesh import edges_of as edges_of
from .mesh import euler_characteristic as euler_characteristic
from .mesh import face_areas as face_areas
from .mesh import face_normals as face_normals
from .mesh import icosphere as icosphere
from .mesh import plane_mesh as plane_mesh
from .mesh import uv_sphere as uv_sphere
from .mesh import validate_mesh as validate_mesh
from .mesh import vertex_normals as vertex_normals
from .obj import read_obj as read_obj
from .obj import write_obj as write_obj
