"""The sha256 of the public references' manifest.json, kept outside their folder, so that
an edited array together with an edited manifest is refused. Written by
``jaxgfx grade --build-references``."""

PUBLIC_DIGEST = "cbf04eee7fb6d15f1515a9a2bc34d5756ccc93477a0bbe886751efc958889bda"
