"""Mutation testing of the test suite: classic bugs injected into the solutions must each be
caught by the test meant to catch them.

Each mutation is a source-text substitution on a solution file, written to a temporary
submission folder and graded by the real grader (workers, references, checks). Mutations of
different modules share a folder, so three grader runs cover all of them; only the test that
must catch each bug is run (``only=``), which keeps the suite fast. That the unmutated
solutions pass those same tests is shown by ``test_grading.py::test_solutions_score_full_marks``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from jaxgfx.grading import grade

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS = ROOT / "solutions"

# (name, module, original text, mutated text, the test that must fail)
MUTATIONS = [
    ("half-pixel offset", "03_rays",
     "    j = (jnp.arange(width) + 0.5) / width\n    i = (jnp.arange(height) + 0.5) / height",
     "    j = jnp.arange(width) / width\n    i = jnp.arange(height) / height", "pixel_centers.values"),
    ("missing perspective divide", "05_pipeline", "    return c[:, :3] / c[:, 3:4]", "    return c[:, :3]",
     "perspective_divide.values"),
    ("row/column-major mix-up", "05_pipeline", "    return vh @ jnp.asarray(mvp_matrix).T",
     "    return vh @ jnp.asarray(mvp_matrix)", "to_clip.values"),
    ("wrong z-buffer initial value", "04_rasterization",
     "    depth = jnp.full((height * width,), jnp.inf, tris.dtype)",
     "    depth = jnp.zeros((height * width,), tris.dtype)", "rasterize.image"),
    ("z-buffer comparison not strict (ties go to the later triangle)", "04_rasterization",
     "        win = inside & (z < depth)", "        win = inside & (z <= depth)", "rasterize.ties"),
    ("top-left rule with the wrong edges", "04_rasterization",
     "    return ((a[1] == b[1]) & (b[0] < a[0])) | (b[1] < a[1])",
     "    return ((a[1] == b[1]) & (b[0] < a[0])) | (b[1] > a[1])", "covers.top_left"),
    ("n.l not clamped", "06_phong", "    direct = jnp.asarray(diffuse) * jnp.maximum(ndotl, 0.0) +",
     "    direct = jnp.asarray(diffuse) * ndotl +", "phong.backlit"),
    ("unnormalised normals", "06_phong", "    n = _normalize(jnp.asarray(n))", "    n = jnp.asarray(n)",
     "phong.unnormalised"),
    ("wrong reflection vector", "06_phong", "    return 2 * jnp.sum(n * w, axis=-1, keepdims=True) * n - w",
     "    return w - 2 * jnp.sum(n * w, axis=-1, keepdims=True) * n", "reflect.values"),
    ("shadow bias with the wrong sign", "09_shadow_maps", "    lit = depth <= stored + bias\n    return",
     "    lit = depth <= stored - bias\n    return", "shadow_test.self_shadow"),
    ("degrees for radians", "02_camera",
     "    ry = jnp.tan(jnp.deg2rad(jnp.asarray(fov_y_deg, jnp.result_type(float))) / 2)",
     "    ry = jnp.tan(jnp.asarray(fov_y_deg, jnp.result_type(float)) / 2)", "half_extents.values"),
    ("pinhole offset in the fourth column, as the notes print it", "02_camera",
     "        jnp.stack([h, z, a, z]),\n        jnp.stack([z, h, b, z]),",
     "        jnp.stack([h, z, z, a]),\n        jnp.stack([z, h, z, b]),", "pinhole.values"),
    ("pinhole offset divided by z", "02_camera", "    return jnp.stack([h * x / z + a, h * y / z + b,",
     "    return jnp.stack([h * x / z + a / z, h * y / z + b / z,", "pinhole_project.values"),
    ("biased Monte Carlo estimator (pdf of a cosine sampler with uniform samples)", "10_rendering_equation",
     "    pdf = 1.0 / (2 * jnp.pi)", "    pdf = 1.0 / jnp.pi", "irradiance_mc.unbiased"),
    ("furnace path weight without the cosine", "10_rendering_equation",
     "        throughput = throughput * (albedo / jnp.pi) * cos[depth] / (1.0 / (2 * jnp.pi))",
     "        throughput = throughput * (albedo / jnp.pi) / (1.0 / (2 * jnp.pi))", "furnace.unbiased"),
    ("cosine-weighted directions where uniform ones are asked for", "10_rendering_equation",
     "    z = u[0]\n", "    z = jnp.sqrt(u[0])\n", "sample_hemisphere.distribution"),
    ("Loop beta(n) off (cos / 8)", "11_loop",
     "    return (5.0 / 8.0 - (3.0 / 8.0 + jnp.cos(2 * jnp.pi / n) / 4.0) ** 2) / n",
     "    return (5.0 / 8.0 - (3.0 / 8.0 + jnp.cos(2 * jnp.pi / n) / 8.0) ** 2) / n", "loop_beta.values"),
    ("Loop odd weights 1/4, 1/4 instead of 3/8, 1/8", "11_loop",
     "    return 3.0 / 8.0 * (a + b) + 1.0 / 8.0 * (c + d)", "    return 1.0 / 4.0 * (a + b) + 1.0 / 4.0 * (c + d)",
     "odd_vertex.values"),
    ("spline tangent factor s/2", "12_splines", "    return s * (p[2:] - p[:-2])", "    return 0.5 * s * (p[2:] - p[:-2])",
     "cardinal_tangents.values"),
    ("scale matrix as printed in the notes, diag(s1, s1, s3)", "01_transforms", "    return _embed(jnp.diag(s))",
     "    return _embed(jnp.diag(s.at[1].set(s[0])))", "scale.values"),
    ("rotation transposed (clockwise)", "01_transforms",
     "jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z])", "jnp.stack([jnp.stack([c, s, z]), jnp.stack([-s, c, z])",
     "rotate_z.values"),
    ("gradient ascent instead of descent", "13_differentiable", "        return rho - learning_rate * grad(",
     "        return rho + learning_rate * grad(", "fit_albedo.recovers"),
]


def _folders(tmp: Path) -> list[tuple[Path, list[tuple]]]:
    """Deal the mutations into folders with at most one mutation per module."""
    folders: list[tuple[Path, list[tuple]]] = []
    for m in MUTATIONS:
        for _path, muts in folders:
            if all(x[1] != m[1] for x in muts):
                muts.append(m)
                break
        else:
            folders.append((tmp / f"mutant{len(folders)}", [m]))
    for path, muts in folders:
        path.mkdir(parents=True)
        for name, module, old, new, _ in muts:
            text = (SOLUTIONS / f"{module}.py").read_text()
            assert text.count(old) == 1, f"mutation {name!r}: the original text is not in the solution once"
            (path / f"{module}.py").write_text(text.replace(old, new))
    return folders


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mutants")
    out = []
    for path, muts in _folders(tmp):
        targets = [f"{m[1]}/{m[4]}" for m in muts]
        # One worker at a time: a second would import JAX and compile the same helpers again.
        res = grade(path, only=targets, modules=sorted({m[1] for m in muts}), feedback_dir=path / "feedback",
                    jobs=1)
        out.append((path, muts, res))
    return out


def test_at_least_twelve_classic_bugs():
    assert len(MUTATIONS) >= 12
    assert len({m[4] for m in MUTATIONS}) == len(MUTATIONS)  # each caught by a test of its own


@pytest.mark.parametrize("mutation", MUTATIONS, ids=[m[0] for m in MUTATIONS])
def test_mutation_is_caught(graded, mutation):
    name, module, _, _, test = mutation
    for _path, muts, res in graded:
        if mutation in muts:
            r = res.get(f"{module}/{test}")
            assert r.status == "failed", f"the bug {name!r} was not caught by {module}/{test}"
            assert r.score < r.max_score and r.reason == "wrong", (name, r.reason, r.message)
            assert r.message, "a failing test must say what is wrong"
            return
    raise AssertionError(f"mutation {name!r} was not graded")


def test_image_tests_write_a_diff_picture(graded):
    for _path, _muts, res in graded:
        try:
            r = res.get("04_rasterization/rasterize.image")
        except KeyError:
            continue
        assert r.images and all(Path(p).exists() and Path(p).stat().st_size < 200_000 for p in r.images)
        assert "image diff (reference | submission | difference)" in r.message
        return
    raise AssertionError("the rasterize.image mutant was not graded")
