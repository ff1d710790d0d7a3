"""``companion`` command-line entry point (argparse); thin: each subcommand lives in
``companion/commands/<name>.py`` and exposes ``register(subparsers)``.

Errors a user can cause are :class:`companion.errors.CompanionError`; they are printed as
one line ``companion: error: ...`` with exit status 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from companion import __version__
from companion.errors import CompanionError

__all__ = ["main", "build_parser"]

# Subcommand modules, in the order `companion --help` lists them. A module that is missing
# (a capability not built yet) is skipped, so the CLI always starts.
_COMMANDS = (
    "plan",
    "evaluate",
    "avoid",
    "sim_vehicle",
    "demo",
    "run",
    "gcs",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description=(
            "Plan safe UAV paths over terrain (ASPSO), avoid moving obstacles (ECAVF) and fly "
            "them on PX4 / ArduPilot over MAVLink."
        ),
        epilog="Run `companion <command> --help` for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"companion {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for name in _COMMANDS:
        try:
            module = importlib.import_module(f"companion.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"companion.commands.{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CompanionError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
