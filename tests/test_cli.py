"""The command line, run as a user would (in-process through `main` to share the JIT cache)."""

import json

import numpy as np

from jaxgfx.cli import main


def test_render_seed_sphere_npy(tmp_path, capsys):
    out = tmp_path / "c.npy"
    png = tmp_path / "c.png"
    assert main(["render", "seed-sphere", "--npy", str(out), "-o", str(png)]) == 0
    img = np.load(out)
    assert img.shape == (65, 65, 3) and img.dtype == np.float32
    assert np.allclose(img[32, 32], 1 / np.sqrt(2), atol=1e-5)
    text = capsys.readouterr().out
    assert "compile" in text and "render" in text and png.exists()


def test_render_overrides_and_bad_scene(tmp_path, capsys):
    out = tmp_path / "d.npy"
    assert main(["render", "seed-sphere", "--width", "9", "--height", "7", "--npy", str(out)]) == 0
    assert np.load(out).shape == (7, 9, 3)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"camera": {"position": [0, 0, 1], "target": [0, 0, 0]},
                               "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": -2, "material": "m"}],
                               "materials": {"m": {}}}))
    assert main(["render", str(bad)]) == 2
    assert "objects[0].radius" in capsys.readouterr().err


def test_info_json(capsys):
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["jaxgfx"] and "default" in info["scenes"] and info["devices"]
