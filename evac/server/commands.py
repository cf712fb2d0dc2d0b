"""``evac serve``."""

from __future__ import annotations

import argparse
from pathlib import Path

from evac.server.config import ServerConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``serve``."""
    serve = subparsers.add_parser("serve", help="run the localization and routing server",
                                  description="FastAPI server: localizes device frames on the floorplan, keeps "
                                  "the live density map and answers every device with its route. API at /v1, "
                                  "OpenAPI at /docs, dashboard at /.")
    serve.add_argument("--map", type=Path, default=None, help="map bundle directory (without it: poses only)")
    serve.add_argument("--floorplan", type=Path, required=True, help="floorplan YAML")
    serve.add_argument("--workers", type=int, default=2, help="localization worker processes")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--tick-hz", type=float, default=5.0, help="density/field recomputation rate")
    serve.add_argument("--client-ttl", type=float, default=10.0, help="seconds until a silent client expires")
    serve.set_defaults(func=run_serve)



def run_serve(args: argparse.Namespace) -> int:
    """Serve until interrupted."""
    from evac.server.launch import build_service, serve

    config = ServerConfig(floorplan=args.floorplan, map_dir=args.map, workers=args.workers,
                          tick_hz=args.tick_hz, client_ttl_s=args.client_ttl)
    serve(build_service(config), host=args.host, port=args.port)
    return 0
