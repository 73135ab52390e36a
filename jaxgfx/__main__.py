"""``python -m jaxgfx``: the same command line as the ``jaxgfx`` script."""

from .cli import main

raise SystemExit(main())
