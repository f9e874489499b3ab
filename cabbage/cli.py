"""The ``cabbage`` command line.

Each subcommand lives in ``cabbage/commands/<name>.py`` and exposes
``register(subparsers) -> argparse.ArgumentParser`` which sets ``func`` (a callable taking the
parsed ``argparse.Namespace`` and returning an exit status).  Errors Cabbage raises on purpose
(``CabbageError``) become one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from cabbage.errors import CabbageError

#: Subcommand modules in the order ``cabbage --help`` lists them.
COMMANDS: tuple[str, ...] = (
    "shape", "check", "grow", "metrics", "evaluate", "tradeoff", "cad", "app",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="cabbage",
        description="Grow curled, ruffled open surfaces by differential growth.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        module = importlib.import_module(f"cabbage.commands.{name.replace('-', '_')}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 refused input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except CabbageError as exc:
        print(f"cabbage {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`: not an error
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"cabbage {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
