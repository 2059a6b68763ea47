"""``python -m torchfuzzy``: the command line."""

from .cli import run

run()
