"""``python -m torchfuzzy``: the command line."""

from .cli import main

raise SystemExit(main())
