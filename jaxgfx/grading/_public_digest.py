"""The sha256 of the public references' manifest.json, kept outside their folder, so that
an edited array together with an edited manifest is refused. Written by
``jaxgfx grade --build-references``."""

PUBLIC_DIGEST = "c706fc6fff847cecc6db93276d0799837d1ef2ccf69aba92cc18be4b3d0c5603"
