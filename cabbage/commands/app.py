"""``cabbage app``: the interactive web app (a viser server; open the printed address)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cabbage.errors import MeshError, ParameterError


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "app",
        help="grow a surface interactively in the browser",
        description="Start the Cabbage web app: the surface grows at once in a background "
        "process and streams to every browser tab that opens the printed address.",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--init", metavar="SHAPE", default=None,
                     help="built-in initial shape: disk (default), annulus, mobius, "
                     "punctured-torus")
    src.add_argument("--mesh", metavar="FILE", help="initial mesh file (.obj .ply .stl .off .glb)")
    src.add_argument("--scene", metavar="FILE.toml", help="scene file with the whole setup")
    p.add_argument("--seed", type=int, default=None,
                   help="random variation of the --init shape (omit for the canonical one)")
    p.add_argument("--host", default="127.0.0.1",
                   help="interface to listen on (default 127.0.0.1: this machine only; "
                   "0.0.0.0 makes the app reachable from the network)")
    p.add_argument("--port", type=int, default=8080,
                   help="TCP port (default 8080; the next free one if taken; 0: any free port)")
    p.add_argument("--max-vertices", type=int, default=30_000,
                   help="pause when the mesh reaches this many vertices (default 30000)")
    p.add_argument("--steps-per-frame", type=int, default=1,
                   help="simulation steps between two view updates (default 1)")
    p.add_argument("--history-mb", type=float, default=1000.0,
                   help="memory the kept states of the history may take, MB (default 1000; "
                   "earlier states are thinned out beyond it)")
    p.add_argument("--paused", action="store_true", help="start paused instead of growing")
    p.set_defaults(func=run)
    return p


def scene_from_args(args: argparse.Namespace):
    """The :class:`~cabbage.scene.Scene` the arguments describe (validated)."""
    from cabbage.mesh.shapes import SHAPES
    from cabbage.scene import Scene

    if args.seed is not None and (args.mesh or args.scene):
        raise ParameterError("--seed applies to --init shapes only")
    if args.seed is not None and args.seed < 0:
        raise ParameterError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.scene:
        return Scene.load(args.scene)
    if args.mesh:
        path = Path(args.mesh)
        if not path.is_file():
            raise MeshError(f"mesh file '{path}' does not exist")
        return Scene(shape=None, mesh=str(path.resolve()))
    shape = args.init or "disk"
    if shape not in SHAPES:
        raise ParameterError(f"unknown shape {shape!r}; allowed: {', '.join(SHAPES)}")
    return Scene(shape=shape, shape_seed=args.seed)


def check_args(args: argparse.Namespace) -> None:
    """Refuse out-of-range numbers with a message naming the option and its range."""
    if not 0 <= args.port <= 65535:
        raise ParameterError(f"--port must be in 0..65535, got {args.port}")
    if not 100 <= args.max_vertices <= 1_000_000:
        raise ParameterError(f"--max-vertices must be in 100..1000000, got {args.max_vertices}")
    if not 1 <= args.steps_per_frame <= 20:
        raise ParameterError(f"--steps-per-frame must be in 1..20, got {args.steps_per_frame}")
    if not args.host.strip():
        raise ParameterError("--host must not be empty")
    check_host(args.host)
    if not 10 <= args.history_mb <= 1_000_000:
        raise ParameterError(f"--history-mb must be in 10..1000000, got {args.history_mb:g}")


_HOST_ADVICE = "use 127.0.0.1 (this machine only) or 0.0.0.0 (every interface of this machine)"


def check_host(host: str) -> None:
    """Refuse a ``--host`` this machine cannot listen on, before the server starts.

    The web server would otherwise wait silently (a name that does not resolve) or try port
    after port (an address of another machine).
    """
    import ipaddress
    import re
    import socket

    if host != host.strip():
        raise ParameterError(f"--host {host!r} has spaces around it; {_HOST_ADVICE}")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if re.fullmatch(r"[0-9.]+", host):
            raise ParameterError(
                f"--host {host!r} is not a valid IP address; {_HOST_ADVICE}"
            ) from None
        try:  # a name: resolve it (only this machine's own names are of use)
            infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
        except (socket.gaierror, UnicodeError):
            raise ParameterError(
                f"--host {host!r} is not a name this machine knows; {_HOST_ADVICE}"
            ) from None
    else:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        infos = [(family, socket.SOCK_STREAM, 0, "", (host, 0))]
    for family, kind, proto, _, address in infos:
        try:
            with socket.socket(family, kind, proto) as probe:
                probe.bind((address[0], 0))
            return
        except OSError:
            continue
    raise ParameterError(f"--host {host!r} is not an address of this machine; {_HOST_ADVICE}")


def run(args: argparse.Namespace) -> int:
    check_args(args)
    scene = scene_from_args(args)
    from cabbage.app.main import App

    app = App(
        scene, host=args.host, port=args.port, playing=not args.paused,
        steps_per_frame=args.steps_per_frame, max_vertices=args.max_vertices,
        history_mb=args.history_mb,
    )
    print(f"Cabbage app: open {app.url} in a browser (Ctrl-C stops)", flush=True)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"note: listening on {args.host}, so other machines can reach the app",
              file=sys.stderr)
    try:
        app.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0
