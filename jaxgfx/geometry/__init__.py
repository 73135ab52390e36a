"""Geometry: Loop subdivision, cardinal cubic splines, triangle meshes and OBJ files."""

from .mesh import (
    MeshReport as MeshReport,
    cube as cube,
    edges_of as edges_of,
    euler_characteristic as euler_characteristic,
    face_areas as face_areas,
    face_normals as face_normals,
    icosphere as icosphere,
    plane_mesh as plane_mesh,
    uv_sphere as uv_sphere,
    validate_mesh as validate_mesh,
    vertex_normals as vertex_normals,
)
from .obj import read_obj as read_obj, write_obj as write_obj
