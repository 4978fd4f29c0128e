"""Helpers shared by the command modules: progress bars, job counts, path arguments."""

from __future__ import annotations

import argparse
import os
import sys

from ffls.progress import ProgressCallback


def jobs(args: argparse.Namespace) -> int:
    """Worker count from ``--jobs`` (default: the machine's cores)."""
    return args.jobs or os.cpu_count() or 1


def progress(args: argparse.Namespace, description: str) -> ProgressCallback:
    """A ``callback(done, total)`` that draws a tqdm bar on a terminal, quiet otherwise or with -q.

    The library's long functions take such a callback; only the CLI draws anything.
    """
    if getattr(args, "quiet", False) or not sys.stderr.isatty():
        return lambda done, total: None
    from tqdm import tqdm

    state: dict[str, tqdm] = {}

    def update(done: int, total: int) -> None:
        bar = state.get("bar")
        if bar is None:
            bar = state["bar"] = tqdm(total=total, desc=description, unit="img", leave=True)
        bar.total = total
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()

    return update


def add_subcommand(sub: argparse._SubParsersAction, name: str, help: str, example: str,
                   description: str | None = None) -> argparse.ArgumentParser:
    """Add a subcommand whose ``--help`` ends with a worked example."""
    p = sub.add_parser(
        name, help=help, description=description or help,
        epilog=f"Example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        conflict_handler="resolve",  # a command may redefine a global option for itself
    )
    # The global options also work after the command (`ffls lights CAP -q`).  SUPPRESS leaves
    # a value given before the command in place when the option is not repeated after it.
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show tracebacks")
    p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress bars")
    p.add_argument("--jobs", type=int, default=argparse.SUPPRESS, metavar="N",
                   help="worker processes for per-photo work (default: all cores)")
    return p
