"""The worked numbers in docs/phong.md are recomputed here from the formula, not trusted."""

from pathlib import Path

import numpy as np

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_seed_sphere_table_in_phong_page():
    text = (DOCS / "phong.md").read_text()
    h = np.array([1.0, 0, 0])
    n = h
    wi = (np.array([2.0, 0, 1]) - h) / np.linalg.norm(np.array([2.0, 0, 1]) - h)
    v = (np.array([3.0, 0, 0]) - h) / 2.0
    wr = 2 * (n @ wi) * n - wi
    diffuse = 0.5 * max(0.0, n @ wi)
    specular = 0.5 * max(0.0, v @ wr) ** 1.0
    k = diffuse + specular
    for value in (wi[0], n @ wi, wr[0], v @ wr, diffuse, specular, k):
        assert f"{value:.8f}" in text, f"{value:.8f} missing from docs/phong.md"
    assert f"{-wr[2]:.8f}" in text and np.isclose(k, 2**-0.5)
    # The errata's "what if the exponent were 1/2" numbers.
    wrong = 0.5 * (v @ wr) ** 0.5
    assert f"{wrong:.4f}" in text and f"{diffuse + wrong:.4f}" in text


def test_readme_quick_start_has_two_sh_blocks():
    import re

    text = (DOCS.parent / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```sh\n(.*?)```", section, re.S)
    assert len(blocks) == 2
    assert "jaxgfx render" in blocks[0] and "pytest" in blocks[1]
