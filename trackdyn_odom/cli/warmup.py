"""``trackdyn-odom warmup`` (and ``ros2 run trackdyn_odom warmup``): the model kernels compiled
into the numba cache once."""
from __future__ import annotations

import argparse
import sys

from .common import CliError

HELP = ("compile the model kernels into the numba cache once (after an install), so that the "
        "node's first start is warm")
DESCRIPTION = None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No options."""


def main(args: argparse.Namespace) -> int:
    """Build the numba cache now (after an install, or in a deployment step), so that the
    node's and the demo's first start loads the kernels instead of compiling them."""
    from ..model._numba_cache import PROBLEM, compile_notice, effective_cache_dir
    from ..model.stepping import warm_up_kernels

    if PROBLEM:                  # compiling into a temporary directory would warm nothing up
        raise CliError(PROBLEM[0])
    with compile_notice(lambda text: print(text, file=sys.stderr, flush=True)) as compiled:
        seconds = warm_up_kernels()
    state = "compiled" if compiled else "already cached, loaded"
    print(f"model kernels {state} in {seconds:.1f} s ({effective_cache_dir()})")
    return 0
