"""The per-ray kernels that every tracer calls (private): vectors in a struct-of-arrays layout,
the scene's static layout, intersection and ray offsets, the BSDF with its sampling, and the
lights. ``docs/architecture.md`` says which module owns what."""
