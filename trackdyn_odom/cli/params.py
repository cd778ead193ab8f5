"""``trackdyn-odom params``: the parameter reference generated from the parameter spec."""
from __future__ import annotations

import argparse
import sys

from .common import _write

HELP = ("print the parameter reference generated from the parameter spec (doc/parameters.md, "
        "config/node_example.yaml)")
DESCRIPTION = ("Print every model and node parameter with its unit, default, range and "
               "meaning, as Markdown (doc/parameters.md) or as a fully commented parameter "
               "file (config/node_example.yaml).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    kind = parser.add_mutually_exclusive_group(required=True)
    kind.add_argument("--markdown", action="store_true", help="the Markdown reference")
    kind.add_argument("--example-yaml", action="store_true",
                      help="the commented example parameter file")
    parser.add_argument("--output", metavar="FILE", help="write it here instead of printing it")


def main(args: argparse.Namespace) -> int:
    """Print (or write) a document generated from the parameter spec."""
    from ..tools.io import paramdoc

    text = paramdoc.markdown() if args.markdown else paramdoc.example_yaml()
    if args.output:
        _write(args.output, text)
    else:
        sys.stdout.write(text)
    return 0
