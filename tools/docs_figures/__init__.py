"""Pictures of the docs (``python -m tools.docs_figures.<name>`` from the repository root)."""
