"""The sha256 of the public references' manifest.json, kept outside their folder, so that
an edited array together with an edited manifest is refused. Written by
``jaxgfx grade --build-references``."""

PUBLIC_DIGEST = "f060f914af8b451c92956115aab4755dbf01607083d0a0bd927bc54af7126570"
