"""The `ssrloc` command line (the top layer: it imports the experiments, nothing imports it)."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
