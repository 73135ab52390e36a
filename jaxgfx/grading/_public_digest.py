"""The sha256 of the public references' manifest.json, kept outside their folder, so that
an edited array together with an edited manifest is refused. Written by
``jaxgfx grade --build-references``."""

PUBLIC_DIGEST = "ec1e14482e31dbb6835215ab706164226bb406c214cd990ddfe07a35008fee15"
