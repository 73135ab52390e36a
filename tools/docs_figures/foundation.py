"""Pictures for README and the foundation docs: `python -m tools.docs_figures.foundation`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxgfx.cli import _save_png
from jaxgfx.render import render
from jaxgfx.scene import load_scene


def main(out: str = "docs/img") -> None:
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    for name, kw in (("default", {}), ("cornell", {"render": {"width": 192, "height": 192}}),
                     ("seed-sphere", {"render": {"width": 129, "height": 129}})):
        img = np.asarray(render(load_scene(name, overrides=kw)))
        _save_png(str(d / f"scene_{name}.png"), img)
        print(f"wrote {d / f'scene_{name}.png'}")


if __name__ == "__main__":
    main()
