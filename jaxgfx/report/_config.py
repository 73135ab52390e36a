"""The sizes and sweeps of a report run: full, ``--quick`` and ``--tiny``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

SECTIONS = ("montecarlo", "antialias", "soft", "shadows", "tessellation", "precision", "stability",
            "leaveout")

# A fast subset of the stability suite (jaxgfx.stability) for --quick and --tiny: the
# shading-level cases (no render program is compiled), a few seconds instead of the suite's minutes.
QUICK_STABILITY = "shininess or tangent_plane_shading"
MODES = ("full", "quick", "tiny")


@dataclass(frozen=True)
class Config:
    """The sizes and sweeps of one report run (made by :func:`config`)."""

    mode: str  # "full", "quick" (small sizes) or "tiny" (smallest, XLA optimisation off: tests)
    size: int  # image side of most sections
    mc_size: int
    mc_batch_spp: int
    mc_spp: tuple
    mc_ref_spp: int
    aa_spp: tuple
    aa_ref_spp: int
    soft_values: tuple
    shadow_sweeps: tuple  # ((pcf, (sizes...)), ...)
    levels: tuple
    hidden: int
    hidden_sizes: tuple
    leaveout_size: int
    shadow_size: int
    repeats: int
    estimators: tuple = ("uniform", "cosine", "brdf", "nee", "mis")
    precision_methods: tuple = ("raytrace", "raster")
    leaveout_cases: tuple | None = None  # names of jaxgfx.leaveout.cases to run (None: all)
    shading_size: int = 32  # image side of the shading-bound specular leave-out cases
    rounds: int = 5  # interleaved rounds of each leave-out timing pair
    stability_k: str | None = None  # pytest -k expression for the stability suite (None: all)
    compiler_options: tuple = ()  # XLA compiler options, (name, value) pairs
    min_seconds: float = 0.5  # each best-of timing keeps calling until this much time is spent

    @property
    def quick(self) -> bool:
        return self.mode != "full"


_TINY_XLA = (("xla_backend_optimization_level", 0), ("xla_llvm_disable_expensive_passes", True))


def config(mode: str | bool = "full", *, stability_k: str | None = None) -> Config:
    """The sizes of a run: ``"full"`` (docs/report.md), ``"quick"`` (small sizes, every case,
    a fast stability subset) or ``"tiny"`` (the smallest that still gives every table, plot and
    slope: a subset of estimators and cases, programs compiled without XLA optimisation: for
    tests of the report itself; its numbers mean nothing). ``True``/``False`` mean quick/full.
    ``stability_k`` overrides the pytest ``-k`` selection of the stability suite."""
    if isinstance(mode, bool):
        mode = "quick" if mode else "full"
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if mode == "tiny":
        cfg = Config(mode="tiny", size=8, mc_size=8, mc_batch_spp=4, mc_spp=(4, 8, 16), mc_ref_spp=64,
                     aa_spp=(4, 8, 16), aa_ref_spp=64, soft_values=(1e-3, 1e-5), shadow_sweeps=((1, (4, 8)),),
                     # Level 4 is the default scene's own: its program is soft's hard reference too.
                     levels=(1, 4), hidden=200, hidden_sizes=(8,), leaveout_size=8, shadow_size=8, repeats=1,
                     estimators=("cosine",), precision_methods=("raytrace",),
                     leaveout_cases=("shadows (raytrace)", "specular (raytrace)"), shading_size=8, rounds=3,
                     stability_k=QUICK_STABILITY, compiler_options=_TINY_XLA, min_seconds=0.0)
    elif mode == "quick":
        cfg = Config(mode="quick", size=16, mc_size=16, mc_batch_spp=4, mc_spp=(4, 8, 16), mc_ref_spp=64,
                     aa_spp=(1, 4, 16), aa_ref_spp=64, soft_values=(1e-3, 1e-5, 1e-7),
                     shadow_sweeps=((1, (16, 32)),), levels=(0, 1, 2), hidden=2000,
                     hidden_sizes=(16,), leaveout_size=16, shadow_size=16, repeats=1, shading_size=32,
                     rounds=3, stability_k=QUICK_STABILITY)
    else:
        cfg = Config(mode="full", size=32, mc_size=32, mc_batch_spp=16, mc_spp=(16, 32, 64, 128, 256, 512),
                     mc_ref_spp=4096, aa_spp=(1, 4, 8, 16, 32, 64), aa_ref_spp=1024,
                     soft_values=(1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-9),
                     shadow_sweeps=((1, (64, 128, 256, 512, 1024)), (3, (64, 256, 1024))), levels=(1, 2, 3, 4, 5),
                     hidden=100_000, hidden_sizes=(64, 256), leaveout_size=128, shadow_size=64, repeats=3,
                     shading_size=256, rounds=31)
    if stability_k is not None:
        cfg = dataclasses.replace(cfg, stability_k=stability_k or None)
    return cfg
