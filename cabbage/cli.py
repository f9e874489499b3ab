"""The ``cabbage`` command line.

Each subcommand lives in ``cabbage/commands/<name>.py`` and exposes
``register(subparsers) -> argparse.ArgumentParser`` which sets ``func`` (a callable taking the
parsed ``argparse.Namespace`` and returning an exit status).  Errors Cabbage raises on purpose
(``CabbageError``) become one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from cabbage.errors import CabbageError, RepairableMeshError

#: Subcommand modules in the order ``cabbage --help`` lists them.
COMMANDS: tuple[str, ...] = (
    "shape", "check", "prepare", "grow", "metrics", "evaluate", "tradeoff", "cad", "app",
)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose refusals are one line (and a pointer to ``--help``), status 2.

    argparse prints the whole usage block before its error; for a mistyped option that buries
    the line that says what is wrong.  Subparsers are made with the same class.
    """

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class _Version(argparse.Action):
    """``--version``: the package version and the source tree's commit, looked up only when
    asked (it runs git)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the version and the git commit of the code, then exit")

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        from cabbage import __version__
        from cabbage.evaluate import code_version

        print(f"cabbage {__version__} ({code_version()})")  # (on stdout, as argparse's own)
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = _Parser(
        prog="cabbage",
        description="Grow curled, ruffled open surfaces by differential growth.",
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        module = importlib.import_module(f"cabbage.commands.{name.replace('-', '_')}")
        command = module.register(sub)
        command.set_defaults(command_parser=command)  # what refuses its mistyped options
    return parser


def repair_hint(args: argparse.Namespace) -> str:
    """The ``cabbage prepare`` command line that repairs the mesh file named in ``args``."""
    path = next((getattr(args, k) for k in ("file", "mesh", "input")
                 if isinstance(getattr(args, k, None), str)), None)
    if path is None:
        return "`cabbage prepare` repairs this"
    stem = Path(path).with_suffix("").name
    return f"`cabbage prepare {path} --out {stem}-prepared.ply` repairs this"


class _ClosedPipeSafe:
    """A text stream whose reader may go away (output piped into ``head``): writes after that
    go nowhere instead of raising, so a command still ends with its own exit status."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._to_devnull()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._to_devnull()

    def _to_devnull(self) -> None:
        try:
            fd = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(fd, self._stream.fileno())
            finally:
                os.close(fd)
        except (OSError, ValueError):  # no file descriptor: nothing more to do
            pass

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 a run failed, 2 refused input,
    130 interrupted)."""
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (s if isinstance(s, _ClosedPipeSafe) else _ClosedPipeSafe(s)
                              for s in streams)
    try:
        return _main(argv)
    except KeyboardInterrupt:  # (while the command was still being loaded)
        print("cabbage: interrupted", file=sys.stderr)
        return 130
    finally:
        # flush through the guards: what a pipe still buffers would otherwise meet the closed
        # pipe at the interpreter's exit (status 120 and an "Exception ignored" message)
        for guarded in (sys.stdout, sys.stderr):
            if isinstance(guarded, _ClosedPipeSafe):
                guarded.flush()
        sys.stdout, sys.stderr = streams


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # a mistyped option: refused by the command's own parser, pointing to its help
        args.command_parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        status = args.func(args)
    except CabbageError as exc:
        message = str(exc)
        if isinstance(exc, RepairableMeshError) and args.command != "prepare":
            message += "; " + repair_hint(args)
        print(f"cabbage {args.command}: error: {message}", file=sys.stderr)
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
