"""``jaxgfx bench pathtrace --mesh`` pieces on tiny sizes: the mesh scene, the rays-per-second
table (ours only: the peer is optional) and the Markdown section it writes."""

import numpy as np
import pytest

from jaxgfx.bench import pathtrace as B


def test_sphere_mesh_counts():
    v, f = B.sphere_mesh(20_000)
    assert f.shape == (20_000, 3)
    for n in (200, 2_000, 200_000):
        v, f = B.sphere_mesh(n)
        assert abs(len(f) - n) / n < 0.01
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=1e-12)


def test_mesh_scene_round_trips_through_obj(tmp_path):
    scene = B.mesh_scene(str(tmp_path), 200)
    mesh = scene.objects[0]
    assert mesh.shading == "flat" and mesh.faces.shape[0] == 200
    v, f = B.sphere_mesh(200)
    # The OBJ prints float64 values exactly (repr), so the loaded vertices are the written ones.
    np.testing.assert_allclose(np.asarray(mesh.vertices)[np.asarray(mesh.faces)], v[f], rtol=1e-6, atol=1e-7)
    assert (tmp_path / "sphere.obj").is_file()
    # The rest of the benchmark scene is unchanged.
    from jaxgfx.scene import load_scene

    base = load_scene("sphere-on-floor")
    assert [type(o) for o in base.objects[1:]] == [type(o) for o in scene.objects[1:]]
    assert (base.render.width, base.render.max_depth) == (scene.render.width, scene.render.max_depth)
    assert scene.accel is not None


def test_ray_rates_and_markdown_section(tmp_path):
    scene = B.mesh_scene(str(tmp_path), 200)
    rows = B.ray_rates(scene, None, repeat=1, size=8)
    assert [(r["kind"], r["by"]) for r in rows] == [("camera", "jaxgfx"), ("shadow", "jaxgfx")]
    cam, shadow = rows
    assert cam["rays"] == 64 and 0 < cam["hits"] < 64 and shadow["rays"] == cam["hits"]
    assert all(r["rays_per_s"] > 0 for r in rows)
    # The section replaces only its own heading's text.
    md = tmp_path / "bench.md"
    md.write_text("# Benchmarks\n\n## Path tracer\n\nold analytic text\n\n## Path tracer on a mesh\n\nold mesh\n\n"
                  "## Geometry\n\nkept\n")
    B.replace_section(str(md), "## Path tracer on a mesh\n\n" + "\n".join(B.rays_table(rows)) + "\n",
                      B.MESH_SECTION)
    text = md.read_text()
    assert "old analytic text" in text and "kept" in text and "old mesh" not in text
    assert text.count("| 200 | camera | jaxgfx |") == 1


def test_cli_rejects_bad_mesh_arguments():
    with pytest.raises(SystemExit):
        B.main(["--mesh", "3"])
    with pytest.raises(SystemExit):
        B.main(["--mesh", "--ray-triangles", "20k"])
