"""``evac serve``."""

from __future__ import annotations

import argparse
from pathlib import Path

from evac.core.arguments import (add_allow_leaks_argument, add_conf_arguments, add_floorplan_argument,
                                 add_map_argument, add_step_cost_arguments, positive_float, resolve_conf)
from evac.density.kernel import GAMMA
from evac.localize.localizer import LOCALIZER_CONFS
from evac.routing.grid import BETA
from evac.server.config import ServerConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``serve``."""
    serve = subparsers.add_parser("serve", help="run the localization and routing server",
                                  description="FastAPI server: localizes device frames on the floorplan, keeps "
                                  "the live density map and answers every device with its route. API at /v1, "
                                  "OpenAPI at /docs, dashboard at /. --conf/--config choose the localization workers' localizer "
                                  "settings, --beta/--gamma the routing's step cost. Runs until interrupted.")
    add_floorplan_argument(serve, help="floorplan YAML the routes are planned on")
    add_map_argument(serve, required=False,
                     help="map bundle folder for frame localization (without it: poses only)")
    add_allow_leaks_argument(serve)
    serve.add_argument("--workers", type=int, default=2, help="localization worker processes")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on")
    serve.add_argument("--port", type=int, default=8000, help="TCP port to listen on")
    serve.add_argument("--tick-hz", type=positive_float, default=5.0,
                       help="density map and cost-to-go field recomputations per second")
    serve.add_argument("--client-ttl", type=positive_float, default=10.0,
                       help="seconds until a silent client expires")
    add_step_cost_arguments(serve, beta=BETA, gamma=GAMMA)
    add_conf_arguments(serve, LOCALIZER_CONFS, what="localizer")
    serve.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    """Serve until interrupted."""
    from evac.server.launch import build_service, serve

    config = ServerConfig(floorplan=args.floorplan, map_dir=args.map, allow_leaks=args.allow_leaks,
                          workers=args.workers, tick_hz=args.tick_hz, client_ttl_s=args.client_ttl, beta=args.beta,
                          gamma=args.gamma,
                          localizer=resolve_conf(args, LOCALIZER_CONFS))
    serve(build_service(config), host=args.host, port=args.port)
    return 0
