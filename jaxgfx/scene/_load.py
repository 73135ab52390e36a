"""Scene files (TOML, JSON or a dict) into a validated :class:`Scene` pytree.

Every mistake is reported before any JAX tracing as a :class:`SceneError` (a ``ValueError``)
that names the key path, e.g. ``objects[2].radius: expected a number > 0, got -1``.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from ._types import (
    ESTIMATORS,
    METHODS,
    SHADING_MODES,
    AmbientLight,
    Camera,
    DirectionalLight,
    Environment,
    Material,
    Mesh,
    Plane,
    PointLight,
    RenderSettings,
    Scene,
    Sphere,
    mesh_edges,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["SceneError", "load_scene", "scene_to_dict"]

_MAX_SEED = 2**63 - 1  # jax.random.key takes a signed 64-bit seed
_MAX_MAGNITUDE = 1e30  # float32 overflows at 3.4e38; squared lengths need headroom below that


class SceneError(ValueError):
    """A scene file mistake; ``path`` is the key path (``objects[2].radius``)."""

    def __init__(self, path: str, message: str):
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)


_SECTIONS = {"render", "camera", "lights", "materials", "objects", "environment"}
_RENDER_KEYS = {
    "method", "width", "height", "spp", "max_depth", "seed", "background", "sigma", "gamma",
    "shadow_map_size", "shadow_bias", "pcf", "estimator", "sampler", "tessellation",
    "cull_backfaces", "smooth_shadows", "antialias",
}
_CAMERA_KEYS = {"position", "target", "direction", "up", "fov_y", "near", "far", "fx", "fy", "cx", "cy",
                "world_to_camera", "camera_to_world", "axes", "projection", "ortho_height"}
_INTRINSICS = ("fx", "fy", "cx", "cy")
PROJECTIONS = ("perspective", "orthographic")
CAMERA_AXES = ("opengl", "opencv")
RIGID_TOLERANCE = 1e-4  # |R^T R - I| and |last row - (0, 0, 0, 1)|: six printed digits pass
_MATERIAL_DEFAULTS = {
    "emission": [0.0, 0.0, 0.0],
    "ambient": [0.0, 0.0, 0.0],
    "diffuse": [0.5, 0.5, 0.5],
    "specular": [0.0, 0.0, 0.0],
    "shininess": 1.0,
    "mirror": [0.0, 0.0, 0.0],
    "transmission": [0.0, 0.0, 0.0],
    "ior": 1.5,
}
_TRANSFORM_KEYS = {"transform", "translate", "rotate_deg", "scale"}
_OBJECT_KEYS = {
    "sphere": {"type", "center", "radius", "material", "tessellation"} | _TRANSFORM_KEYS,
    "plane": {"type", "point", "normal", "size", "material", "tangent"} | _TRANSFORM_KEYS,
    "mesh": {"type", "path", "vertices", "faces", "normals", "uvs", "shading", "material"} | _TRANSFORM_KEYS,
}
_TEXTURE_KEYS = ("diffuse_texture", "emission_texture")
_SAMPLERS = ("independent", "stratified", "sobol")


# --------------------------------------------------------------------------------------------
# Small typed readers. Each takes the key path so that errors can name it.


def _describe(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _number(v: Any, path: str, *, lo=None, lo_open=False, hi=None, hi_open=False,
            allow_inf=False) -> float:
    if not _is_number(v):
        raise SceneError(path, f"expected a number, got {_describe(v)}")
    x = float(v)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise SceneError(path, f"expected a finite number, got {x}")
    if abs(x) > _MAX_MAGNITUDE and not math.isinf(x):
        raise SceneError(path, f"{x:g} is too large: |value| must be <= {_MAX_MAGNITUDE:g} to fit float32")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise SceneError(path, f"expected a number {'>' if lo_open else '>='} {lo:g}, got {x:g}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise SceneError(path, f"expected a number {'<' if hi_open else '<='} {hi:g}, got {x:g}")
    return x


def _integer(v: Any, path: str, *, lo=None, hi=None) -> int:
    if isinstance(v, bool) or not (
        isinstance(v, (int, np.integer)) or (isinstance(v, float) and v.is_integer())
    ):
        raise SceneError(path, f"expected an integer, got {_describe(v)}")
    x = int(v)
    if lo is not None and x < lo:
        raise SceneError(path, f"expected an integer >= {lo}, got {x}")
    if hi is not None and x > hi:
        raise SceneError(path, f"expected an integer <= {hi}, got {x}")
    return x


def _vector(v: Any, path: str, n: int = 3, *, nonneg=False, nonzero=False) -> np.ndarray:
    if isinstance(v, (str, bytes)) or not isinstance(v, (Sequence, np.ndarray)):
        raise SceneError(path, f"expected a list of {n} numbers, got {_describe(v)}")
    if len(v) != n:
        raise SceneError(path, f"expected a list of {n} numbers, got {len(v)}: {_describe(v)}")
    out = np.array([_number(x, f"{path}[{i}]") for i, x in enumerate(v)], np.float64)
    if nonneg and np.any(out < 0):
        raise SceneError(path, f"expected non-negative values, got {out.tolist()}")
    if nonzero and not np.any(out != 0):
        raise SceneError(path, "expected a non-zero vector (it gives a direction), got all zeros")
    return out


def _bool(v: Any, path: str) -> bool:
    if not isinstance(v, bool):
        raise SceneError(path, f"expected true or false, got {_describe(v)}")
    return v


def _choice(v: Any, path: str, choices: Sequence[str]) -> str:
    if not isinstance(v, str) or v not in choices:
        raise SceneError(path, f"expected one of {', '.join(map(repr, choices))}, got {_describe(v)}")
    return v


def _table(v: Any, path: str) -> Mapping:
    if not isinstance(v, Mapping):
        raise SceneError(path, f"expected a table (mapping), got {_describe(v)}")
    return v


def _check_keys(d: Mapping, path: str, allowed: set, required: Sequence[str] = ()) -> None:
    for k in d:
        if k not in allowed:
            hint = ", ".join(sorted(allowed))
            raise SceneError(f"{path}.{k}" if path else str(k), f"unknown key; allowed here: {hint}")
    for k in required:
        if k not in d:
            raise SceneError(f"{path}.{k}" if path else k, "missing required key")


# --------------------------------------------------------------------------------------------


def _transform_of(d: Mapping, path: str) -> np.ndarray | None:
    """Object transform: ``transform`` (4x4 row-major) or translate @ Rz Ry Rx @ scale."""
    if "transform" in d:
        if any(k in d for k in ("translate", "rotate_deg", "scale")):
            raise SceneError(f"{path}.transform", "give either transform or translate/rotate_deg/scale, not both")
        m = d["transform"]
        if isinstance(m, (str, bytes)) or not isinstance(m, Sequence) or len(m) != 4:
            raise SceneError(f"{path}.transform", "expected a 4x4 row-major matrix (4 lists of 4 numbers)")
        rows = np.stack([_vector(r, f"{path}.transform[{i}]", 4) for i, r in enumerate(m)])
        if not np.allclose(rows[3], [0, 0, 0, 1]):
            raise SceneError(f"{path}.transform[3]", f"expected [0, 0, 0, 1] (an affine transform), got {rows[3].tolist()}")
        # Relative to the matrix's own size: a uniform scale of 1e-6 (micrometres to metres) is
        # not singular, though its determinant is 1e-18.
        sv = np.linalg.svd(rows[:3, :3], compute_uv=False)
        if not sv[0] > 0 or sv[-1] <= 1e-12 * sv[0]:
            raise SceneError(f"{path}.transform", "matrix is singular (it flattens the object)")
        return rows
    if not any(k in d for k in ("translate", "rotate_deg", "scale")):
        return None
    m = np.eye(4)
    if "scale" in d:
        s = d["scale"]
        sv = np.full(3, _number(s, f"{path}.scale")) if _is_number(s) else _vector(s, f"{path}.scale")
        if np.any(sv == 0):
            raise SceneError(f"{path}.scale", "a zero scale flattens the object")
        m = np.diag([*sv, 1.0]) @ m
    if "rotate_deg" in d:
        rx, ry, rz = np.deg2rad(_vector(d["rotate_deg"], f"{path}.rotate_deg"))
        cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
        r_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        r_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        r_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        rot = np.eye(4)
        rot[:3, :3] = r_z @ r_y @ r_x
        m = rot @ m
    if "translate" in d:
        t = np.eye(4)
        t[:3, 3] = _vector(d["translate"], f"{path}.translate")
        m = t @ m
    return m


def _similarity_scale(m: np.ndarray, path: str, what: str) -> float:
    lin = m[:3, :3]
    s = abs(np.linalg.det(lin)) ** (1 / 3)
    if not np.allclose(lin @ lin.T, s * s * np.eye(3), rtol=1e-6, atol=1e-9 * s * s):
        raise SceneError(path, f"a {what} only takes rotations, translations and uniform scales; "
                         "use a mesh for a non-uniform scale or shear")
    return s


def _unit(v: np.ndarray) -> np.ndarray:
    """Normalise without overflow: divide by the largest component first."""
    v = v / np.max(np.abs(v))
    return v / np.linalg.norm(v)


def _rigid(v: Any, path: str) -> np.ndarray:
    """A 4x4 row-major rigid transform (rotation with det +1, translation, last row 0 0 0 1)."""
    if isinstance(v, (str, bytes)) or not isinstance(v, (Sequence, np.ndarray)) or len(v) != 4:
        raise SceneError(path, f"expected a 4x4 matrix as 4 rows of 4 numbers, got {_describe(v)}")
    m = np.stack([_vector(row, f"{path}[{i}]", 4) for i, row in enumerate(v)])
    if np.max(np.abs(m[3] - [0, 0, 0, 1])) > RIGID_TOLERANCE:
        raise SceneError(path, f"the last row must be [0, 0, 0, 1], got {m[3].tolist()}: a camera "
                         "pose is rigid (no projection part)")
    rot = m[:3, :3]
    err = np.max(np.abs(rot.T @ rot - np.eye(3)))
    if err > RIGID_TOLERANCE:
        raise SceneError(path, f"the upper-left 3x3 block is not a rotation (|R^T R - I| = {err:.2g} > "
                         f"{RIGID_TOLERANCE:g}): a camera pose has no scale or shear")
    if np.linalg.det(rot) < 0:
        raise SceneError(path, "the rotation has determinant -1 (a mirror): flip one camera axis, "
                         "or choose the other axes convention (axes = 'opengl' or 'opencv')")
    return m


def pose_to_look_at(matrix: np.ndarray, *, kind: str, axes: str):
    """``(position, target, up)`` of a rigid camera pose (float64 numpy).

    ``kind`` is ``"camera_to_world"`` or ``"world_to_camera"``; ``axes`` says which camera
    axes the matrix uses: ``"opengl"`` (x right, y up, looking down -z) or ``"opencv"`` (x right,
    y down, z forward: OpenCV and COLMAP extrinsics). :func:`jaxgfx.transforms.look_at` of the
    result gives the same world-to-camera rotation (OpenGL axes) up to rounding."""
    m = np.asarray(matrix, np.float64)
    if kind == "world_to_camera":
        rot = m[:3, :3].T
        position = -rot @ m[:3, 3]
    else:
        rot, position = m[:3, :3], m[:3, 3]
    up, back = rot[:, 1], rot[:, 2]  # the columns: the camera axes in world space
    if axes == "opencv":  # OpenCV's y and z are OpenGL's -y and -z
        up, back = -up, -back
    return position, position - back, up


def _camera(c: Mapping, arr) -> Camera:
    """The ``[camera]`` table (docs/scene-format.md)."""
    _check_keys(c, "camera", _CAMERA_KEYS)
    pose = [k for k in ("world_to_camera", "camera_to_world") if k in c]
    if len(pose) == 2:
        raise SceneError("camera.camera_to_world", "give either world_to_camera or camera_to_world, not both")
    if pose:
        key = pose[0]
        for k in ("position", "target", "direction", "up"):
            if k in c:
                raise SceneError(f"camera.{k}", f"camera.{key} gives the pose: leave out position, "
                                 "target, direction and up (or drop the matrix)")
        axes = _choice(c.get("axes", "opengl"), "camera.axes", CAMERA_AXES)
        position, target, up = pose_to_look_at(_rigid(c[key], f"camera.{key}"), kind=key, axes=axes)
    else:
        if "axes" in c:
            raise SceneError("camera.axes", "axes describes a pose matrix: give camera.world_to_camera "
                             "or camera.camera_to_world with it, or leave it out")
        if "position" not in c:
            raise SceneError("camera.position", "missing required key (or give a pose matrix: "
                             "camera.world_to_camera or camera.camera_to_world)")
        position = _vector(c["position"], "camera.position")
        if "target" in c and "direction" in c:
            raise SceneError("camera.direction", "give either target or direction, not both")
        if "target" in c:
            target = _vector(c["target"], "camera.target")
            # Relative to the coordinates' size: a scene modelled at 1e-9 is fine, while a target
            # that float32 cannot tell from the position leaves no view direction.
            if np.linalg.norm(target - position) <= 1e-6 * max(np.linalg.norm(target), np.linalg.norm(position)):
                raise SceneError("camera.target", "target equals position (to 1e-6 of their size): the view "
                                 "direction is undefined; move the target away from the camera")
        elif "direction" in c:
            target = position + _vector(c["direction"], "camera.direction", nonzero=True)
        else:
            raise SceneError("camera.target", "missing required key (give target or direction)")
        up = _vector(c.get("up", [0, 1, 0]), "camera.up", nonzero=True)
        view = target - position
        if np.linalg.norm(np.cross(_unit(view), _unit(up))) < 1e-6:
            raise SceneError("camera.up", f"up {up.tolist()} is parallel to the view direction "
                             f"{view.tolist()}: choose an up vector not along the view")
    projection = _choice(c.get("projection", "perspective"), "camera.projection", PROJECTIONS)
    orthographic = projection == "orthographic"
    given = [k for k in _INTRINSICS if k in c]
    if given and len(given) < 4:
        missing = [k for k in _INTRINSICS if k not in c]
        raise SceneError(f"camera.{missing[0]}", f"intrinsics come as all four of fx, fy, cx, cy; "
                         f"got {', '.join(given)}, missing {', '.join(missing)}")
    intrinsics = None
    if given:
        if "fov_y" in c:
            raise SceneError("camera.fov_y", "camera.fov_y and camera.fx, fy, cx, cy both give the "
                             "film: keep one of them")
        if "ortho_height" in c:
            raise SceneError("camera.ortho_height", "camera.ortho_height and camera.fx, fy, cx, cy both "
                             "give the film: keep one of them")
        intrinsics = [_number(c["fx"], "camera.fx", lo=0, lo_open=True),
                      _number(c["fy"], "camera.fy", lo=0, lo_open=True),
                      _number(c["cx"], "camera.cx"), _number(c["cy"], "camera.cy")]
    fov_y = ortho_height = None
    if orthographic:
        if "fov_y" in c:
            raise SceneError("camera.fov_y", "an orthographic camera has no field of view: give "
                             "camera.ortho_height (film height in world units) or fx, fy, cx, cy")
        if intrinsics is None:
            if "ortho_height" not in c:
                raise SceneError("camera.ortho_height", "an orthographic camera needs its film: "
                                 "ortho_height (full height in world units) or fx, fy, cx, cy")
            ortho_height = _number(c["ortho_height"], "camera.ortho_height", lo=0, lo_open=True)
    else:
        if "ortho_height" in c:
            raise SceneError("camera.ortho_height", "ortho_height is for projection = 'orthographic'; "
                             "a perspective camera takes fov_y or fx, fy, cx, cy")
        if intrinsics is None:
            fov_y = _number(c.get("fov_y", 45.0), "camera.fov_y", lo=0, lo_open=True, hi=180, hi_open=True)
    near = _number(c.get("near", 0.1), "camera.near", lo=0, lo_open=True)
    far = _number(c.get("far", 100.0), "camera.far")
    if far <= near:
        raise SceneError("camera.far", f"expected far > near ({near:g}), got {far:g}")
    def leaf(x):  # the film keys not in use are no leaves
        return None if x is None else arr(x)

    fx, fy, cx, cy = (leaf(v) for v in (intrinsics or (None,) * 4))
    return Camera(arr(position), arr(target), arr(up), leaf(fov_y), arr(near), arr(far),
                  fx=fx, fy=fy, cx=cx, cy=cy, ortho_height=leaf(ortho_height), orthographic=orthographic)


# --------------------------------------------------------------------------------------------
# Light types of the scene file. Each is its class (``jaxgfx._core.lights``) and how each of its
# keys is read: the key is the class's field of the same name. A new light type is its class
# and one entry here; loading, validation and ``scene_to_dict`` follow from the entry.

_REQUIRED = object()


class LightKey(NamedTuple):
    """How a light's key is read: ``read(value, key_path)`` validates it, ``default`` (or
    required), ``static`` for a compile-time field (passed as is, not as an array)."""

    read: Any
    default: Any = _REQUIRED
    static: bool = False


class LightType(NamedTuple):
    cls: type
    keys: Mapping[str, LightKey]


def _read_position(v, path):
    return _vector(v, path)


def _read_colour(v, path):
    return _vector(v, path, nonneg=True)


def _read_direction(v, path):
    return _unit(_vector(v, path, nonzero=True))


def _read_falloff(v, path):
    return _choice(v, path, ("none", "inverse_square"))


_COLOUR = LightKey(_read_colour, [1.0, 1.0, 1.0])
_SHADOWS = LightKey(_bool, False, static=True)

LIGHT_TYPES: dict[str, LightType] = {
    "point": LightType(PointLight, {"position": LightKey(_read_position), "color": _COLOUR,
                                    "falloff": LightKey(_read_falloff, "none", static=True),
                                    "cast_shadows": _SHADOWS}),
    "directional": LightType(DirectionalLight, {"direction": LightKey(_read_direction), "color": _COLOUR,
                                                "cast_shadows": _SHADOWS}),
    "ambient": LightType(AmbientLight, {"color": _COLOUR}),
}


def _light(lt: Mapping, p: str, arr) -> Any:
    """The light of table ``lt`` at key path ``p``, by its entry in :data:`LIGHT_TYPES`."""
    if "type" not in lt:
        raise SceneError(f"{p}.type", f"missing required key ({', '.join(LIGHT_TYPES)})")
    kind = _choice(lt["type"], f"{p}.type", tuple(LIGHT_TYPES))
    entry = LIGHT_TYPES[kind]
    _check_keys(lt, p, {"type", *entry.keys})
    fields = {}
    for key, spec in entry.keys.items():
        if key in lt:
            value = spec.read(lt[key], f"{p}.{key}")
        elif spec.default is _REQUIRED:
            raise SceneError(f"{p}.{key}", "missing required key")
        else:
            value = spec.default
        fields[key] = value if spec.static else arr(value)
    return entry.cls(**fields)


def _light_to_dict(lt) -> dict:
    for kind, entry in LIGHT_TYPES.items():
        if type(lt) is entry.cls:
            out: dict = {"type": kind}
            for key, spec in entry.keys.items():
                v = getattr(lt, key)
                out[key] = v if spec.static else np.asarray(v, np.float64).tolist()
            return out
    raise TypeError(f"scene_to_dict: light type {type(lt).__name__} has no entry in LIGHT_TYPES")


def _perpendicular(n: np.ndarray) -> np.ndarray:
    a = np.eye(3)[np.argmin(np.abs(n))]
    return _unit(np.cross(n, a))


def _read_mesh_source(d: Mapping, path: str, base_dir: Path | None):
    if "path" in d:
        if "vertices" in d or "faces" in d:
            raise SceneError(f"{path}.path", "give either path or vertices and faces, not both")
        p = d["path"]
        if not isinstance(p, str):
            raise SceneError(f"{path}.path", f"expected a file name, got {_describe(p)}")
        full = Path(p) if Path(p).is_absolute() or base_dir is None else base_dir / p
        if not full.is_file():
            raise SceneError(f"{path}.path", f"file not found: {full}")
        from ..io import read_mesh

        try:  # the extension chooses the reader (.obj, .ply, .stl, .gltf, .glb)
            mesh = read_mesh(full)
        except (ValueError, ModuleNotFoundError) as e:
            raise SceneError(f"{path}.path", str(e)) from None
        return (np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), mesh.normals,
                None if mesh.uvs is None else np.asarray(mesh.uvs, np.float64))
    for k in ("vertices", "faces"):
        if k not in d:
            raise SceneError(f"{path}.{k}", "missing required key (a mesh needs path, or vertices and faces)")
    verts, faces = d["vertices"], d["faces"]
    for k, seq in (("vertices", verts), ("faces", faces)):
        if isinstance(seq, (str, bytes)) or not isinstance(seq, (Sequence, np.ndarray)):
            raise SceneError(f"{path}.{k}", f"expected a list of triples, got {_describe(seq)}")
    if len(verts) == 0:
        raise SceneError(f"{path}.vertices", "empty mesh: expected at least 3 vertices")
    if len(faces) == 0:
        raise SceneError(f"{path}.faces", "empty mesh: expected at least one face")
    v = np.stack([_vector(x, f"{path}.vertices[{i}]") for i, x in enumerate(verts)])
    f = np.stack([
        np.array([_integer(j, f"{path}.faces[{i}][{c}]") for c, j in enumerate(_face3(x, f"{path}.faces[{i}]"))])
        for i, x in enumerate(faces)
    ])
    return v, f, None, None


def _corner_values(d: Mapping, key: str, path: str, v: np.ndarray, f: np.ndarray,
                   from_file: np.ndarray | None, *, n: int, what: str, file_key: str, nonzero: bool):
    """Per-corner values ``(F, 3, n)`` of a mesh's ``key``, or ``None``: the key's list (one
    ``what`` per vertex, or three per face) or else the file's own (``file_key``)."""
    if key not in d:
        return from_file
    if "path" in d:
        raise SceneError(f"{path}.{key}", f"a mesh read from a file takes its {key} from the file "
                         f"({file_key}); give {key} only with vertices and faces")
    raw = d[key]
    if isinstance(raw, (str, bytes)) or not isinstance(raw, (Sequence, np.ndarray)):
        raise SceneError(f"{path}.{key}", f"expected a list of {what} {key}, got {_describe(raw)}")
    per_corner = len(raw) > 0 and isinstance(raw[0], (Sequence, np.ndarray)) and len(raw[0]) == 3 \
        and isinstance(raw[0][0], (Sequence, np.ndarray))
    if per_corner:
        if len(raw) != len(f):
            raise SceneError(f"{path}.{key}", f"three {what} per face expected for {len(f)} faces, "
                             f"got {len(raw)} entries; or give one {what} per vertex")
        return np.stack([np.stack([_vector(c, f"{path}.{key}[{i}][{k}]", n, nonzero=nonzero)
                                   for k, c in enumerate(_face3(x, f"{path}.{key}[{i}]"))])
                         for i, x in enumerate(raw)])
    if len(raw) != len(v):
        raise SceneError(f"{path}.{key}", f"one {what} per vertex expected ({len(v)} vertices), "
                         f"got {len(raw)}; or give three per face, [[a, b, c], ...]")
    return np.stack([_vector(x, f"{path}.{key}[{i}]", n, nonzero=nonzero) for i, x in enumerate(raw)])[f]


def _mesh_normals(d: Mapping, path: str, v: np.ndarray, f: np.ndarray, from_file: np.ndarray | None):
    """Per-corner normals ``(F, 3, 3)`` of a mesh, or ``None``: the ``normals`` key (one per
    vertex, or three per face) or else the file's own (OBJ ``vn``)."""
    return _corner_values(d, "normals", path, v, f, from_file, n=3, what="[x, y, z]", file_key="OBJ vn",
                          nonzero=True)


def _mesh_uvs(d: Mapping, path: str, v: np.ndarray, f: np.ndarray, from_file: np.ndarray | None):
    """Texture coordinates per corner ``(F, 3, 2)`` of a mesh, or ``None``: the ``uvs`` key (one
    ``[u, v]`` per vertex, or three per face) or else the file's own (OBJ ``vt``)."""
    return _corner_values(d, "uvs", path, v, f, from_file, n=2, what="[u, v]", file_key="OBJ vt",
                          nonzero=False)


def _texture(value: Any, path: str, base_dir: Path | None) -> np.ndarray:
    """A texture: an image file (PNG/JPEG sRGB decoded to linear, EXR linear; alpha dropped)
    or a nested array ``(H, W, 3)`` of linear values; ``(H, W, 3)`` float64, finite, >= 0."""
    if isinstance(value, str):
        full = Path(value) if Path(value).is_absolute() or base_dir is None else base_dir / value
        if not full.is_file():
            raise SceneError(path, f"file not found: {full}")
        from ..io import read_image

        try:
            img = np.asarray(read_image(full), np.float64)[..., :3]
        except (ValueError, ModuleNotFoundError, OSError) as e:
            raise SceneError(path, str(e)) from None
    else:
        try:
            img = np.asarray(value, np.float64)
        except (ValueError, TypeError):
            raise SceneError(path, "expected an image file name or a nested array of shape (H, W, 3), "
                             f"got {_describe(value)}") from None
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
            raise SceneError(path, f"expected an array of shape (H, W, 3) (rows of [r, g, b] texels), "
                             f"got shape {img.shape}")
    if not np.all(np.isfinite(img)):
        raise SceneError(path, "expected finite texel values, got NaN or inf")
    if np.any(img < 0):
        raise SceneError(path, "expected non-negative texel values (linear colours)")
    return img


def _face3(x, path):
    if isinstance(x, (str, bytes)) or not isinstance(x, (Sequence, np.ndarray)) or len(x) != 3:
        raise SceneError(path, f"expected 3 vertex indices (triangles only), got {_describe(x)}")
    return x


def _check_faces(v: np.ndarray, f: np.ndarray, path: str) -> None:
    if f.size == 0:
        raise SceneError(f"{path}.faces", "empty mesh: expected at least one face")
    bad = np.argwhere((f < 0) | (f >= len(v)))
    if len(bad):
        i, c = bad[0]
        raise SceneError(f"{path}.faces[{i}][{c}]",
                         f"vertex index {int(f[i, c])} out of range: the mesh has {len(v)} vertices (0-based)")
    if not np.all(np.isfinite(v)):
        i = int(np.argwhere(~np.isfinite(v))[0, 0])
        raise SceneError(f"{path}.vertices[{i}]", "expected finite numbers, got NaN or inf")


def _parse_source(src: Any) -> tuple[Mapping, Path | None, str | None]:
    if isinstance(src, Mapping):
        return src, None, None
    if isinstance(src, (str, os.PathLike)):
        p = Path(src)
        if not p.exists() and isinstance(src, str) and p.suffix == "":
            from .. import scenes

            if src in scenes.names():
                p = scenes.path(src)
            else:
                raise SceneError("", f"no scene file {src!r} and no built-in scene of that name "
                                 f"(built-in: {', '.join(scenes.names())})")
        if not p.is_file():
            raise SceneError("", f"scene file not found: {p}")
        # TOML and JSON are UTF-8 whatever the locale; utf-8-sig also takes the byte-order mark
        # that Windows editors write.
        try:
            text = p.read_bytes().decode("utf-8-sig")
        except UnicodeDecodeError as e:
            line = p.read_bytes()[: e.start].count(b"\n") + 1
            raise SceneError("", f"{p}: line {line}: not UTF-8 text (byte 0x{e.object[e.start]:02x}); "
                             "save the scene file as UTF-8") from None
        try:
            if p.suffix.lower() == ".json":
                data = json.loads(text)
            elif p.suffix.lower() == ".toml":
                data = tomllib.loads(text)
            else:
                raise SceneError("", f"unknown scene file type {p.suffix!r}: use .toml or .json")
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
            raise SceneError("", f"{p}: not valid {p.suffix[1:].upper()}: {e}") from None
        if not isinstance(data, Mapping):
            raise SceneError("", f"{p}: the top level must be a table/object")
        return data, p.parent, str(p)
    raise SceneError("", f"load_scene expects a path or a dict, got {type(src).__name__}")


def load_scene(src: Any, *, dtype: Any = jnp.float32, overrides: Mapping | None = None) -> Scene:
    """Load and validate a scene.

    Args:
      src: path to a ``.toml``/``.json`` file, a built-in scene name (``"seed-sphere"``), or a
        ``dict`` with the same structure.
      dtype: float dtype of the leaves (``jnp.float64`` needs ``jax.enable_x64``).
      overrides: optional ``{"render": {"width": 128}, ...}`` merged over the file's tables.

    Raises:
      SceneError (a ValueError) naming the key path of the first mistake found.
    """
    data, base_dir, source = _parse_source(src)
    if overrides:
        data = _merge(data, overrides)
    if jnp.dtype(dtype) == jnp.float64 and jnp.asarray(0.0, jnp.float64).dtype != jnp.float64:
        raise ValueError("load_scene: dtype=float64 needs 64-bit mode: wrap in `with jax.enable_x64(True):`")
    _check_keys(data, "", _SECTIONS, required=("camera", "objects"))

    def arr(x):
        return jnp.asarray(np.asarray(x, np.float64), dtype)

    # [render]
    r = _table(data.get("render", {}), "render")
    _check_keys(r, "render", _RENDER_KEYS)
    method = _choice(r.get("method", "raytrace"), "render.method", METHODS)
    width = _integer(r.get("width", 65), "render.width", lo=1, hi=16384)
    height = _integer(r.get("height", 65), "render.height", lo=1, hi=16384)
    spp = _integer(r.get("spp", 1), "render.spp", lo=1)
    max_depth = _integer(r.get("max_depth", 8), "render.max_depth", lo=-1)
    if max_depth == 0:
        raise SceneError("render.max_depth", "expected >= 1, or -1 for no limit; got 0")
    seed = _integer(r.get("seed", 0), "render.seed", lo=0, hi=_MAX_SEED)
    background = _vector(r.get("background", [0, 0, 0]), "render.background", nonneg=True)
    sigma = _number(r.get("sigma", 1e-4), "render.sigma", lo=0, lo_open=True)
    gamma = _number(r.get("gamma", 1e-4), "render.gamma", lo=0, lo_open=True)
    sm_size = _integer(r.get("shadow_map_size", 1024), "render.shadow_map_size", lo=1, hi=16384)
    bias = _number(r.get("shadow_bias", 0.005), "render.shadow_bias", lo=0)
    pcf = _integer(r.get("pcf", 3), "render.pcf", lo=1, hi=31)
    if pcf % 2 == 0:
        raise SceneError("render.pcf", f"expected an odd kernel width (1, 3, 5, ...), got {pcf}")
    estimator = _choice(r.get("estimator", "mis"), "render.estimator", ESTIMATORS)
    sampler = _choice(r.get("sampler", "independent"), "render.sampler", _SAMPLERS)
    tess = _integer(r.get("tessellation", 3), "render.tessellation", lo=0, hi=8)
    settings = RenderSettings(
        background=arr(background), sigma=arr(sigma), gamma=arr(gamma), shadow_bias=arr(bias),
        method=method, width=width, height=height, spp=spp, max_depth=max_depth, seed=seed,
        shadow_map_size=sm_size, pcf=pcf, estimator=estimator, sampler=sampler, tessellation=tess,
        cull_backfaces=_bool(r.get("cull_backfaces", False), "render.cull_backfaces"),
        smooth_shadows=_bool(r.get("smooth_shadows", False), "render.smooth_shadows"),
        antialias=_bool(r.get("antialias", False), "render.antialias"),
    )

    # [camera]
    camera = _camera(_table(data["camera"], "camera"), arr)

    # [[lights]]
    lights_raw = data.get("lights", [])
    if not isinstance(lights_raw, Sequence) or isinstance(lights_raw, (str, bytes)):
        raise SceneError("lights", "expected a list of light tables ([[lights]])")
    lights = []
    for i, lt in enumerate(lights_raw):
        p = f"lights[{i}]"
        lights.append(_light(_table(lt, p), p, arr))

    # [materials.NAME]
    mats_raw = _table(data.get("materials", {}), "materials")
    materials = {}
    for name, m in mats_raw.items():
        p = f"materials.{name}"
        m = _table(m, p)
        _check_keys(m, p, set(_MATERIAL_DEFAULTS) | set(_TEXTURE_KEYS) | {"texture_wrap"})
        textures = {k: arr(_texture(m[k], f"{p}.{k}", base_dir)) for k in _TEXTURE_KEYS if k in m}
        if "texture_wrap" in m:
            textures["texture_wrap"] = _choice(m["texture_wrap"], f"{p}.texture_wrap", ("repeat", "clamp"))
        vals = {}
        for k, default in _MATERIAL_DEFAULTS.items():
            if k in ("shininess", "ior"):
                vals[k] = _number(m.get(k, default), f"{p}.{k}", lo=0 if k == "shininess" else 1e-6)
            else:
                vals[k] = _vector(m.get(k, default), f"{p}.{k}", nonneg=True)
        terms = frozenset(k for k in ("emission", "ambient", "diffuse", "specular", "mirror", "transmission")
                          if np.any(vals[k] > 0))
        materials[name] = Material(**{k: arr(v) for k, v in vals.items()}, terms=terms, **textures)

    # [[objects]]
    objs_raw = data["objects"]
    if not isinstance(objs_raw, Sequence) or isinstance(objs_raw, (str, bytes)):
        raise SceneError("objects", "expected a list of object tables ([[objects]])")
    objects = []
    for i, o in enumerate(objs_raw):
        p = f"objects[{i}]"
        o = _table(o, p)
        if "type" not in o:
            raise SceneError(f"{p}.type", "missing required key (sphere, plane or mesh)")
        kind = _choice(o["type"], f"{p}.type", tuple(_OBJECT_KEYS))
        _check_keys(o, p, _OBJECT_KEYS[kind], required=("material",))
        mat = o["material"]
        if not isinstance(mat, str) or mat not in materials:
            known = ", ".join(sorted(materials)) or "none defined"
            raise SceneError(f"{p}.material", f"unknown material {_describe(mat)}; defined: {known}")
        xf = _transform_of(o, p)
        if kind == "sphere":
            for k in ("center", "radius"):
                if k not in o:
                    raise SceneError(f"{p}.{k}", "missing required key")
            center = _vector(o["center"], f"{p}.center")
            radius = _number(o["radius"], f"{p}.radius", lo=0, lo_open=True)
            if xf is not None:
                radius *= _similarity_scale(xf, f"{p}.transform", "sphere")
                center = xf[:3, :3] @ center + xf[:3, 3]
            tess = o.get("tessellation")
            objects.append(Sphere(arr(center), arr(radius), mat,
                                  tessellation=None if tess is None else _integer(tess, f"{p}.tessellation", lo=0, hi=8)))
        elif kind == "plane":
            for k in ("point", "normal"):
                if k not in o:
                    raise SceneError(f"{p}.{k}", "missing required key")
            point = _vector(o["point"], f"{p}.point")
            normal = _vector(o["normal"], f"{p}.normal", nonzero=True)
            normal = _unit(normal)
            bounded = "size" in o
            size = _number(o["size"], f"{p}.size", lo=0, lo_open=True) if bounded else 1.0
            if "tangent" in o:
                t = _vector(o["tangent"], f"{p}.tangent", nonzero=True)
                t0 = np.linalg.norm(t)
                t = t - normal * (t @ normal)
                if np.linalg.norm(t) < 1e-9 * t0:
                    raise SceneError(f"{p}.tangent", "tangent is parallel to the normal")
                tangent = t / np.linalg.norm(t)
            else:
                tangent = _perpendicular(normal)
            if xf is not None:
                s = _similarity_scale(xf, f"{p}.transform", "plane") if bounded else 1.0
                point = xf[:3, :3] @ point + xf[:3, 3]
                normal = np.linalg.inv(xf[:3, :3]).T @ normal
                normal /= np.linalg.norm(normal)
                tangent = xf[:3, :3] @ tangent
                tangent -= normal * (tangent @ normal)
                tangent /= np.linalg.norm(tangent)
                size *= s
            objects.append(Plane(arr(point), arr(normal), arr(tangent), arr(size), mat, bounded=bounded))
        else:
            v, f, file_normals, file_uvs = _read_mesh_source(o, p, base_dir)
            _check_faces(v, f, p)
            normals = _mesh_normals(o, p, v, f, file_normals)
            uvs = _mesh_uvs(o, p, v, f, file_uvs)
            if uvs is None and any(getattr(materials[mat], k) is not None for k in _TEXTURE_KEYS):
                raise SceneError(f"{p}.uvs", f"material {mat!r} has a texture but this mesh has no "
                                 "texture coordinates: give uvs (one [u, v] per vertex) or use a "
                                 "file with vt")
            shading = _choice(o.get("shading", "smooth"), f"{p}.shading", SHADING_MODES)
            if xf is not None:
                v = v @ xf[:3, :3].T + xf[:3, 3]
                if normals is not None:  # normals transform by the inverse transpose
                    normals = normals @ np.linalg.inv(xf[:3, :3])
                if np.linalg.det(xf[:3, :3]) < 0:
                    # A mirroring transform turns counter-clockwise faces clockwise; reversing
                    # each face (and its per-corner data) keeps the front side the front, as
                    # cull_backfaces expects.
                    f = f[:, ::-1]
                    normals = None if normals is None else normals[:, ::-1]
                    uvs = None if uvs is None else uvs[:, ::-1]
            if normals is not None:
                length = np.linalg.norm(normals, axis=-1, keepdims=True)
                normals = np.where(length > 0, normals / np.where(length > 0, length, 1), 0.0)
            objects.append(Mesh(arr(v), jnp.asarray(f, jnp.int32), mat,
                                normals=None if normals is None else arr(normals), shading=shading,
                                uvs=None if uvs is None else arr(uvs), edges=mesh_edges(f)))
    if not objects:
        raise SceneError("objects", "the scene has no objects")

    # [environment]
    env = _table(data.get("environment", {}), "environment")
    _check_keys(env, "environment", {"radiance"})
    environment = Environment(arr(_vector(env.get("radiance", [0, 0, 0]), "environment.radiance", nonneg=True)))

    scene = Scene(settings, camera, tuple(lights), materials, tuple(objects), environment,
                  accel=None, source=source)
    return _with_accel(scene)


def _with_accel(scene: Scene) -> Scene:
    """Build the BVH over mesh triangles once, at load time (numpy; topology is static)."""
    from ..accel import mesh_bvh

    bvh = mesh_bvh([o for o in scene.objects if isinstance(o, Mesh)], dtype=scene.dtype)
    if bvh is None:
        return scene
    import equinox as eqx

    return eqx.tree_at(lambda s: s.accel, scene, bvh, is_leaf=lambda x: x is None)


def _merge(base: Mapping, over: Mapping) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def scene_to_dict(scene: Scene) -> dict:
    """The scene as a plain dict in the file format (for writing a fitted scene back out)."""
    def lst(x):
        return np.asarray(x, np.float64).tolist()

    r = scene.render
    out: dict = {
        "render": {
            "method": r.method, "width": r.width, "height": r.height, "spp": r.spp,
            "max_depth": r.max_depth, "seed": r.seed, "background": lst(r.background),
            "sigma": float(r.sigma), "gamma": float(r.gamma), "shadow_map_size": r.shadow_map_size,
            "shadow_bias": float(r.shadow_bias), "pcf": r.pcf, "estimator": r.estimator,
            "sampler": r.sampler, "tessellation": r.tessellation,
            "cull_backfaces": r.cull_backfaces, "smooth_shadows": r.smooth_shadows,
            "antialias": r.antialias,
        },
        "camera": {
            "position": lst(scene.camera.position), "target": lst(scene.camera.target),
            "up": lst(scene.camera.up), "near": float(scene.camera.near), "far": float(scene.camera.far),
        },
        "lights": [_light_to_dict(lt) for lt in scene.lights],
        "materials": {},
        "objects": [],
        "environment": {"radiance": lst(scene.environment.radiance)},
    }
    cam, cam_out = scene.camera, out["camera"]
    for k in ("fov_y", "ortho_height", *_INTRINSICS):
        if getattr(cam, k) is not None:
            cam_out[k] = float(getattr(cam, k))
    if cam.orthographic:
        cam_out["projection"] = "orthographic"
    for name, m in scene.materials.items():
        out["materials"][name] = {
            k: (float(getattr(m, k)) if k in ("shininess", "ior") else lst(getattr(m, k)))
            for k in _MATERIAL_DEFAULTS
        }
        for k in _TEXTURE_KEYS:
            if getattr(m, k) is not None:
                out["materials"][name][k] = lst(getattr(m, k))
        if m.texture_wrap != "repeat":
            out["materials"][name]["texture_wrap"] = m.texture_wrap
    for o in scene.objects:
        if isinstance(o, Sphere):
            d = {"type": "sphere", "center": lst(o.center), "radius": float(o.radius), "material": o.material}
            if o.tessellation is not None:
                d["tessellation"] = o.tessellation
        elif isinstance(o, Plane):
            d = {"type": "plane", "point": lst(o.point), "normal": lst(o.normal),
                 "tangent": lst(o.tangent), "material": o.material}
            if o.bounded:
                d["size"] = float(o.size)
        else:
            d = {"type": "mesh", "vertices": lst(o.vertices), "faces": np.asarray(o.faces).tolist(),
                 "material": o.material, "shading": o.shading}
            if o.normals is not None:
                d["normals"] = lst(o.normals)
            if o.uvs is not None:
                d["uvs"] = lst(o.uvs)
        out["objects"].append(d)
    return out
