"""jaxgfx.io: images (PNG, EXR, .npy) and meshes (OBJ, PLY, STL, glTF, GLB) as users bring them.

The mesh files are written here by hand, from the format specifications, so that the readers are
checked against files that no part of jaxgfx (or trimesh's writer) produced.
"""

import base64
import json
import struct
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import jaxgfx
from jaxgfx.cli import main
from jaxgfx.geometry import icosphere
from jaxgfx.io import (
    IMAGE_FORMATS,
    MESH_FORMATS,
    read_image,
    read_mesh,
    srgb_decode,
    srgb_encode,
    tonemap,
    write_image,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

OpenEXR = pytest.importorskip("OpenEXR")
trimesh = pytest.importorskip("trimesh")


# --- Images ----------------------------------------------------------------------------------


def _srgb_reference(x):
    """IEC 61966-2-1 encoding, written out again for the tests."""
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def test_png_round_trip_is_within_8_bit_quantisation(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (6, 7, 3)).astype(np.float32) ** 2  # dense near black, where sRGB is steep
    write_image(tmp_path / "a.png", img)
    back = read_image(tmp_path / "a.png")
    assert back.shape == img.shape and back.dtype == np.float32
    # Writing rounds the encoded value to the nearest k/255, so in the encoded domain the error is
    # at most half a step; reading decodes k/255 exactly, and float32 adds ~1e-7.
    err = np.abs(_srgb_reference(back.astype(np.float64)) - _srgb_reference(img.astype(np.float64)))
    assert err.max() <= 0.5 / 255 + 1e-6
    # Decoding is the inverse of encoding (float64, away from the clamp).
    x = rng.uniform(0, 1, 1000)
    np.testing.assert_allclose(srgb_decode(srgb_encode(x)), x, rtol=1e-12, atol=1e-15)


def test_png_alpha_grey_and_16_bit(tmp_path):
    from skimage import io as skio

    rgba = np.zeros((3, 4, 4), np.float32)
    rgba[..., :3] = 0.25
    rgba[..., 3] = 0.5
    write_image(tmp_path / "a.png", rgba)
    raw = skio.imread(tmp_path / "a.png")
    assert raw.shape == (3, 4, 4)
    assert np.all(raw[..., 3] == 128)  # alpha is linear: round(0.5 * 255) = 128
    assert np.all(raw[..., 0] == round(255 * _srgb_reference(0.25)))
    grey16 = np.full((2, 3), 40000, np.uint16)
    skio.imsave(tmp_path / "g.png", grey16, check_contrast=False)
    g = read_image(tmp_path / "g.png")
    assert g.shape == (2, 3, 3)
    x = 40000 / 65535
    np.testing.assert_allclose(g, ((x + 0.055) / 1.055) ** 2.4, rtol=1e-6)  # float32 result


def test_exr_round_trip_is_exact_and_readable_by_openexr(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.lognormal(0, 2, (5, 4, 4)).astype(np.float32)  # HDR values far above 1, with alpha
    write_image(tmp_path / "a.exr", img)
    with OpenEXR.File(str(tmp_path / "a.exr"), separate_channels=True) as f:
        ch = f.channels()
        stacked = np.stack([ch[c].pixels for c in "RGBA"], axis=2)
    np.testing.assert_array_equal(stacked, img)  # float32, lossless ZIP: bit for bit
    np.testing.assert_array_equal(read_image(tmp_path / "a.exr"), img)
    # A grey EXR (one Y channel) written by OpenEXR itself reads as three equal channels.
    y = rng.uniform(0, 4, (3, 2)).astype(np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Y": y}) as f:
        f.write(str(tmp_path / "y.exr"))
    np.testing.assert_array_equal(read_image(tmp_path / "y.exr"), np.repeat(y[..., None], 3, 2))


def test_npy_round_trip_and_linear_formats_refuse_a_tone_map(tmp_path):
    img = np.random.default_rng(2).normal(0, 3, (2, 3, 3)).astype(np.float32)
    write_image(tmp_path / "a.npy", img)
    np.testing.assert_array_equal(read_image(tmp_path / "a.npy"), img)
    for name in ("b.npy", "b.exr"):
        with pytest.raises(ValueError, match="apply to .png and .jpg only"):
            write_image(tmp_path / name, img, exposure=1.0)
        with pytest.raises(ValueError, match="apply to .png and .jpg only"):
            write_image(tmp_path / name, img, tonemap="aces")
    np.save(tmp_path / "int.npy", np.zeros((2, 2, 3), np.int32))
    with pytest.raises(ValueError, match="linear float"):
        read_image(tmp_path / "int.npy")


def test_unknown_extensions_name_the_supported_ones(tmp_path):
    img = np.zeros((2, 2, 3), np.float32)
    for call in (lambda: write_image(tmp_path / "x.tiff", img), lambda: read_image(tmp_path / "x.bmp"),
                 lambda: read_image(tmp_path / "noext")):
        with pytest.raises(ValueError, match="supported: " + ", ".join(IMAGE_FORMATS)):
            call()
    with pytest.raises(ValueError, match="supported: " + ", ".join(MESH_FORMATS)):
        read_mesh(tmp_path / "x.fbx")
    with pytest.raises(ValueError, match="JPEG has no alpha"):
        write_image(tmp_path / "x.jpg", np.zeros((2, 2, 4)))
    with pytest.raises(ValueError, match="tonemap: expected one of clip, reinhard, aces"):
        write_image(tmp_path / "x.png", img, tonemap="filmic")


def test_tone_maps_follow_their_formulas():
    rng = np.random.default_rng(3)
    x = rng.lognormal(0, 1.5, (50, 3))
    # clip
    np.testing.assert_array_equal(tonemap(x), np.clip(x, 0, 1))
    # Reinhard et al. 2002, eq. 3, on Rec. 709 luminance: colour * (1 / (1 + L)), then clamped.
    lum = 0.2126 * x[:, 0] + 0.7152 * x[:, 1] + 0.0722 * x[:, 2]
    np.testing.assert_allclose(tonemap(x, method="reinhard"), np.clip(x / (1 + lum)[:, None], 0, 1),
                               rtol=1e-12)
    grey = np.full((1, 3), 1.0)
    np.testing.assert_allclose(tonemap(grey, method="reinhard"), 0.5, rtol=1e-12)  # L / (1 + L) at 1
    # Narkowicz's ACES fit: at 1 it is (2.51 + 0.03) / (2.43 + 0.59 + 0.14) = 2.54 / 3.16 ~ 0.80.
    np.testing.assert_allclose(tonemap(grey, method="aces"), 2.54 / 3.16, rtol=1e-12)
    a = lambda t: t * (2.51 * t + 0.03) / (t * (2.43 * t + 0.59) + 0.14)  # noqa: E731
    np.testing.assert_allclose(tonemap(x, method="aces"), np.clip(a(x), 0, 1), rtol=1e-12)
    # Exposure in stops multiplies by 2**stops before the curve.
    for method in ("clip", "reinhard", "aces"):
        np.testing.assert_allclose(tonemap(x, exposure=-1.5, method=method),
                                   tonemap(x * 2**-1.5, method=method), rtol=1e-12)
    # Huge and non-finite inputs saturate instead of turning into NaN.
    wild = np.array([[np.inf, 1e300, np.nan]])
    for method in ("clip", "reinhard", "aces"):
        assert np.all(np.isfinite(tonemap(wild, method=method)))


# --- The command line --------------------------------------------------------------------------

# The size test_cli also renders, so the compiled program is shared through the test cache.
SMALL = ["--width", "9", "--height", "7"]


def test_cli_exr_equals_npy_and_png_is_its_tone_mapped_encoding(tmp_path, capsys):
    exr, npy = tmp_path / "x.exr", tmp_path / "x.npy"
    assert main(["render", "seed-sphere", *SMALL, "-o", str(exr), "--npy", str(npy)]) == 0
    linear = np.load(npy)
    with OpenEXR.File(str(exr), separate_channels=True) as f:
        ch = f.channels()
        from_exr = np.stack([ch[c].pixels for c in "RGB"], axis=2)
    assert from_exr.dtype == np.float32
    np.testing.assert_array_equal(from_exr, linear)
    assert "wrote" in capsys.readouterr().out
    # The PNG path: exposure, tone map, sRGB and rounding, here against formulas written above.
    png = tmp_path / "x.png"
    write_image(png, linear, exposure=1.0, tonemap="aces")
    from skimage import io as skio

    t = linear.astype(np.float64) * 2.0
    want = np.floor(_srgb_reference(np.clip(t * (2.51 * t + 0.03) / (t * (2.43 * t + 0.59) + 0.14), 0, 1))
                    * 255 + 0.5)
    np.testing.assert_array_equal(skio.imread(png), want.astype(np.uint8))


def test_cli_checks_the_output_before_rendering(tmp_path, capsys):
    assert main(["render", "seed-sphere", "-o", str(tmp_path / "x.tiff")]) == 2
    err = capsys.readouterr().err
    assert "supported: " + ", ".join(IMAGE_FORMATS) in err and "compile" not in err
    assert main(["render", "seed-sphere", "-o", str(tmp_path / "x.exr"), "--exposure", "1"]) == 2
    assert "--exposure/--tonemap" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_fit_reads_exr_and_png_targets(tmp_path):
    from jaxgfx.fit_cli import read_target

    img = np.random.default_rng(4).uniform(0, 2, (3, 4, 3)).astype(np.float32)
    write_image(tmp_path / "t.exr", img)
    np.testing.assert_array_equal(read_target(str(tmp_path / "t.exr")), img)
    write_image(tmp_path / "t.png", img)
    np.testing.assert_array_equal(read_target(str(tmp_path / "t.png")), read_image(tmp_path / "t.png"))
    with pytest.raises(ValueError, match="TARGET: path: no file"):
        read_target(str(tmp_path / "missing.exr"))


def test_version_is_one_value_everywhere(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"jaxgfx {jaxgfx.__version__}"
    project = tomllib.loads((Path(jaxgfx.__file__).parents[1] / "pyproject.toml").read_text())
    # pyproject reads the version from the package, so the two cannot disagree.
    assert "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "jaxgfx.__version__"}


def test_import_jaxgfx_loads_no_file_libraries_and_the_script_prints_the_version():
    code = ("import sys, jaxgfx; print(*[m in sys.modules for m in ('jaxgfx.io', 'trimesh', 'OpenEXR')]); "
            "print(callable(jaxgfx.io.read_mesh), 'trimesh' in sys.modules); "
            "sys.argv = ['jaxgfx', '--version']; import runpy; runpy.run_module('jaxgfx', run_name='__main__')")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["False", "False", "False", "True", "False", "jaxgfx", jaxgfx.__version__]


def test_missing_extras_are_named(tmp_path, monkeypatch):
    (tmp_path / "m.ply").write_text("ply\n")
    (tmp_path / "a.exr").write_bytes(b"")
    monkeypatch.setitem(sys.modules, "trimesh", None)  # import trimesh now fails
    monkeypatch.setitem(sys.modules, "OpenEXR", None)
    with pytest.raises(ModuleNotFoundError, match=r"jaxgfx\[meshes\]"):
        read_mesh(tmp_path / "m.ply")
    with pytest.raises(ModuleNotFoundError, match=r"jaxgfx\[exr\]"):
        read_image(tmp_path / "a.exr")
    with pytest.raises(ModuleNotFoundError, match=r"jaxgfx\[exr\]"):
        write_image(tmp_path / "b.exr", np.zeros((2, 2, 3)))


# --- Meshes ------------------------------------------------------------------------------------


def _mesh():
    """A welded mesh (an icosphere and a quad) with per-corner normals and uvs that have seams.

    Values are float32-representable (glTF stores float32) and the uvs are multiples of 1/8, so
    every format holds them exactly and ``1 - v`` (glTF's flip) is exact too.
    """
    rng = np.random.default_rng(5)
    v, f = icosphere(0)
    v = v * rng.uniform(0.5, 1.5, (len(v), 1))
    quad = np.array([[3, 0, 0], [4, 0, 0], [4, 1, 0], [3, 1, 0]], np.float64)
    v = np.concatenate([v, quad]).astype(np.float32).astype(np.float64)
    tris = np.concatenate([f, [[12, 13, 14], [12, 14, 15]]]).astype(np.int64)  # quad fanned
    n = rng.normal(size=(len(tris), 3, 3))
    n = (n / np.linalg.norm(n, axis=2, keepdims=True)).astype(np.float32).astype(np.float64)
    uv = rng.integers(0, 9, (len(tris), 3, 2)) / 8.0
    return v, tris, n, uv


def _write_obj(path, v, tris, n, uv, quad=True, mtl=None):
    lines = [f"mtllib {mtl}" if mtl else "", "usemtl shiny" if mtl else ""]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    lines += [f"vt {a!r} {b!r}" for a, b in uv.reshape(-1, 2).tolist()]
    lines += [f"vn {a!r} {b!r} {c!r}" for a, b, c in n.reshape(-1, 3).tolist()]
    body = tris[:-2] if quad else tris
    for k, t in enumerate(body):
        lines.append("f " + " ".join(f"{t[c] + 1}/{3 * k + c + 1}/{3 * k + c + 1}" for c in range(3)))
    if quad:  # one 4-corner face, whose fan gives the last two triangles
        k = len(tris) - 2
        # corners 12, 13, 14 carry triangle k's data, 15 carries triangle k+1's third corner.
        ids = [(12, 3 * k + 1), (13, 3 * k + 2), (14, 3 * k + 3), (15, 3 * (k + 1) + 3)]
        lines.append("f " + " ".join(f"{i + 1}/{j}/{j}" for i, j in ids))
    path.write_text("\n".join(lines) + "\n")


def _quad_consistent(tris, n, uv):
    """The quad's fan shares corners 12 and 14: give the second triangle the first one's data there."""
    n, uv = n.copy(), uv.copy()
    n[-1, 0], n[-1, 1] = n[-2, 0], n[-2, 2]
    uv[-1, 0], uv[-1, 1] = uv[-2, 0], uv[-2, 2]
    return n, uv


def _write_ply(path, v, tris, n, uv):
    """ASCII PLY, one vertex per corner (PLY's attributes are per vertex), the quad as a 4-gon."""
    k = len(tris) - 2  # the quad: the fan (0, 1, 2), (0, 2, 3) of triangles k and k + 1
    keep = [*range(3 * k), 3 * k, 3 * k + 1, 3 * k + 2, 3 * (k + 1) + 2]
    corners, normals, uvs = (a.reshape(len(tris) * 3, -1)[keep].tolist() for a in (v[tris], n, uv))
    rows = [f"{x!r} {y!r} {z!r} {a!r} {b!r} {c!r} {s!r} {t!r}"
            for (x, y, z), (a, b, c), (s, t) in zip(corners, normals, uvs, strict=True)]
    faces = [f"3 {3 * j} {3 * j + 1} {3 * j + 2}" for j in range(k)]
    faces.append(f"4 {3 * k} {3 * k + 1} {3 * k + 2} {3 * k + 3}")
    header = ["ply", "format ascii 1.0", f"element vertex {len(rows)}",
              *[f"property double {p}" for p in ("x", "y", "z", "nx", "ny", "nz", "s", "t")],
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    path.write_text("\n".join(header + rows + faces) + "\n")


def _write_stl(path, v, tris):
    out = ["solid mesh"]
    for t in tris:
        out += ["facet normal 0 0 0", " outer loop"]
        out += [f"  vertex {x!r} {y!r} {z!r}" for x, y, z in v[t].tolist()]
        out += [" endloop", "endfacet"]
    out.append("endsolid mesh")
    path.write_text("\n".join(out) + "\n")


def _gltf(v, tris, n, uv, *, translation, scale, glb_path=None, gltf_path=None):
    """glTF 2.0 by hand: one node (translation, scale) -> one mesh, one vertex per corner."""
    pos = v[tris].reshape(-1, 3).astype(np.float32)
    nor = n.reshape(-1, 3).astype(np.float32)
    tex = uv.reshape(-1, 2).copy()
    tex[:, 1] = 1.0 - tex[:, 1]  # glTF's v points down (glTF 2.0, 3.7.2.1)
    tex = tex.astype(np.float32)
    idx = np.arange(len(pos), dtype=np.uint32)
    blobs = [pos.tobytes(), nor.tobytes(), tex.tobytes(), idx.tobytes()]
    offsets = np.cumsum([0] + [len(b) for b in blobs])
    binary = b"".join(blobs)
    views = [{"buffer": 0, "byteOffset": int(offsets[i]), "byteLength": len(b)} for i, b in enumerate(blobs)]
    acc = [
        {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
         "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
        {"bufferView": 1, "componentType": 5126, "count": len(pos), "type": "VEC3"},
        {"bufferView": 2, "componentType": 5126, "count": len(pos), "type": "VEC2"},
        {"bufferView": 3, "componentType": 5125, "count": len(idx), "type": "SCALAR"},
    ]
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": translation, "scale": scale}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                                    "indices": 3, "material": 0}]}],
        "materials": [{"name": "paint", "pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.4, 0.6, 1.0]}}],
        "accessors": acc, "bufferViews": views,
        "buffers": [{"byteLength": len(binary)}],
    }
    if gltf_path is not None:
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
        gltf_path.write_text(json.dumps(doc))
    if glb_path is not None:  # glTF 2.0, 4.4: header, JSON chunk (space-padded), BIN chunk (zero-padded)
        text = json.dumps(doc).encode()
        text += b" " * (-len(text) % 4)
        binary += b"\0" * (-len(binary) % 4)
        body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
        glb_path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)


def _canonical(corners, *per_corner):
    """Triangles as a set, each rotated (orientation kept) to start at its smallest corner."""
    start = np.array([min(range(3), key=lambda c: tuple(t[c])) for t in corners])
    roll = (np.arange(3)[None, :] + start[:, None]) % 3
    rotated = [np.take_along_axis(a, roll[..., None], axis=1) for a in (corners, *per_corner)]
    order = np.lexsort(rotated[0].reshape(len(corners), -1).T[::-1])
    return [r[order] for r in rotated]


def test_obj_per_corner_uvs_normals_and_quads(tmp_path):
    v, tris, n, uv = _mesh()
    _write_obj(tmp_path / "m.obj", v, tris, n, uv)
    m = read_mesh(tmp_path / "m.obj")
    n, uv = _quad_consistent(tris, n, uv)
    np.testing.assert_array_equal(m.vertices, v)
    np.testing.assert_array_equal(m.faces, tris)  # the quad fanned as (0, 1, 2), (0, 2, 3)
    np.testing.assert_allclose(m.normals, n / np.linalg.norm(n, axis=2, keepdims=True), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m.uvs, uv)
    assert m.material == {} and m.materials == {} and m.face_materials is None
    # read_obj keeps its old answer: the same positions and triangles.
    from jaxgfx.geometry.obj import read_obj

    v2, f2 = read_obj(tmp_path / "m.obj")
    np.testing.assert_array_equal(v2, m.vertices)
    np.testing.assert_array_equal(f2, m.faces)


def test_obj_materials_from_mtl(tmp_path):
    v, tris, n, uv = _mesh()
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "m.mtl").write_text(
        "newmtl shiny\nKd 0.1 0.2 0.3\nKs 0.5\nNs 32\nKa 1 1 1\nillum 2\n"
        "map_Kd -s 2 2 1 -clamp on tex\\albedo.png\n"
        "newmtl unused\nKd 1 0 0\n")
    _write_obj(tmp_path / "m.obj", v, tris, n, uv, mtl="lib/m.mtl")
    m = read_mesh(tmp_path / "m.obj")
    np.testing.assert_array_equal(m.material["Kd"], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(m.material["Ks"], [0.5, 0.5, 0.5])  # one value means r r r
    assert m.material["Ns"] == 32.0
    assert m.material["map_Kd"] == str(tmp_path / "lib" / "tex" / "albedo.png")
    assert list(m.materials) == ["shiny", "unused"] and set(m.material) == {"Kd", "Ks", "Ns", "map_Kd"}
    np.testing.assert_array_equal(m.face_materials, np.zeros(len(tris)))
    # Without its MTL file the mesh still reads; the materials are left out with a warning.
    (tmp_path / "lib" / "m.mtl").unlink()
    with pytest.warns(UserWarning, match="material library .* not found"):
        m = read_mesh(tmp_path / "m.obj")
    assert m.material == {} and list(m.materials) == ["shiny"]


@pytest.mark.parametrize(
    "body, line, message",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n", 5, "texture coordinate index 2"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0\n", 4, "'vn' needs 3 numbers"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 x\n", 4, "must be numbers"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//x 3//1\n", 5, "normal index must be an integer"),
    ],
)
def test_obj_attribute_errors_name_the_line(tmp_path, body, line, message):
    (tmp_path / "bad.obj").write_text(body)
    with pytest.raises(ValueError, match=rf"bad\.obj:{line}: .*{message}"):
        read_mesh(tmp_path / "bad.obj")


def test_ply_stl_gltf_glb_load_the_same_triangles_as_the_obj(tmp_path):
    v, tris, n, uv = _mesh()
    _write_obj(tmp_path / "m.obj", v, tris, n, uv)
    n, uv = _quad_consistent(tris, n, uv)
    _write_ply(tmp_path / "m.ply", v, tris, n, uv)
    _write_stl(tmp_path / "m.stl", v, tris)
    translation, scale = [1.0, -2.0, 0.5], [2.0, 1.0, 0.5]
    _gltf(v, tris, n, uv, translation=translation, scale=scale,
          gltf_path=tmp_path / "m.gltf", glb_path=tmp_path / "m.glb")
    ref = read_mesh(tmp_path / "m.obj")
    want = _canonical(ref.vertices[ref.faces], ref.normals, ref.uvs)

    ply = read_mesh(tmp_path / "m.ply")
    assert len(ply.vertices) == 3 * len(tris) - 2  # the file's rows: nothing merged
    got = _canonical(ply.vertices[ply.faces], ply.normals, ply.uvs)
    np.testing.assert_array_equal(got[0], want[0])
    # Both readers scale the same float64 normals to unit length: a rounding or two apart.
    np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got[2], want[2])

    stl = read_mesh(tmp_path / "m.stl")
    assert stl.normals is None and stl.uvs is None
    assert len(stl.vertices) == len(v)  # exact duplicates merged: connected like the OBJ
    np.testing.assert_array_equal(_canonical(stl.vertices[stl.faces])[0], want[0])

    # glTF: the node's transform applies; normals by the inverse transpose, then unit length.
    placed = want[0] * np.array(scale) + np.array(translation)
    normals = want[1] / np.array(scale)
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    for name in ("m.gltf", "m.glb"):
        g = read_mesh(tmp_path / name)
        assert len(g.vertices) == 3 * len(tris)
        got = _canonical(g.vertices[g.faces], g.normals, g.uvs)
        # float32 data placed in float64 on both sides: equal up to rounding of one product-sum.
        np.testing.assert_allclose(got[0], placed, rtol=1e-15, atol=1e-15)
        # Normals: the same float32 values, transformed and scaled to unit length in float64 on
        # both sides: a rounding or two apart.
        np.testing.assert_allclose(got[1], normals, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(got[2], want[2])  # v flipped back to OBJ's v up
        np.testing.assert_allclose(g.material["Kd"], [0.2, 0.4, 0.6], atol=0.5 / 255)  # trimesh keeps uint8
        assert list(g.materials) == ["paint"] and np.all(g.face_materials == 0)


def test_scene_mesh_path_reads_every_format(tmp_path):
    v, tris, n, uv = _mesh()
    _write_obj(tmp_path / "m.obj", v, tris, n, uv)
    n, uv = _quad_consistent(tris, n, uv)
    _write_ply(tmp_path / "m.ply", v, tris, n, uv)
    _write_stl(tmp_path / "m.stl", v, tris)
    _gltf(v, tris, n, uv, translation=[0.0, 0.0, 0.0], scale=[1.0, 1.0, 1.0], glb_path=tmp_path / "m.glb")
    (tmp_path / "m.off").write_text("OFF\n")
    corners = {}
    for ext in ("obj", "ply", "stl", "glb", "off"):
        scene = {"camera": {"position": [0, 0, 5], "target": [0, 0, 0]}, "materials": {"m": {}},
                 "objects": [{"type": "mesh", "path": f"m.{ext}", "material": "m"}]}
        (tmp_path / f"{ext}.json").write_text(json.dumps(scene))
        if ext == "off":
            with pytest.raises(jaxgfx.SceneError, match=r"objects\[0\]\.path: .*supported: \.obj"):
                jaxgfx.load_scene(tmp_path / f"{ext}.json")
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            mesh = jaxgfx.load_scene(tmp_path / f"{ext}.json").objects[0]
        corners[ext] = _canonical(np.asarray(mesh.vertices)[np.asarray(mesh.faces)])[0]
    for ext in ("ply", "stl", "glb"):
        np.testing.assert_array_equal(corners[ext], corners["obj"])
