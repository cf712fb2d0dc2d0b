"""``evac serve``."""

from __future__ import annotations

import argparse
from pathlib import Path

from evac.core.arguments import (add_allow_leaks_argument, add_conf_arguments, add_floorplan_argument,
                                 add_map_argument, add_step_cost_arguments, positive_float, positive_int, resolve_conf)
from evac.core.errors import EvacError
from evac.density.kernel import GAMMA
from evac.localize.localizer import LOCALIZER_CONFS
from evac.routing.grid import BETA
from evac.routing.policy import RECOMMENDED, REPLAN_EVERY_S, PolicyName, resolve
from evac.server.config import BACKENDS, ServerConfig
from evac.server.registry import TOKEN_TTL_S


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
    serve.add_argument("--workers", type=positive_int, default=2, help="localization workers (processes, or Ray replicas)")
    serve.add_argument("--backend", choices=BACKENDS, default="process",
                       help="where localization runs: local worker processes, or Ray actors (pip install .[ray])")
    serve.add_argument("--replicas", type=positive_int, default=None,
                       help="with --backend ray: localization replicas (the same as --workers)")
    serve.add_argument("--ray-address", default=None,
                       help="with --backend ray: the cluster to join (address printed by 'ray start --head', or "
                       "'auto'); default: start a local one")
    serve.add_argument("--no-pinning", action="store_true",
                       help="send each frame to the least busy worker instead of the client's own (frames are "
                       "then tracked from the prior they carry)")
    serve.add_argument("--frame-budget", type=positive_float, default=ServerConfig.frame_budget_s, metavar="S",
                       help="a camera frame that could not be answered within this many seconds (the frames queued "
                       "ahead of it at the worker's mean frame time) is answered as dropped or 503 instead of waiting")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on")
    serve.add_argument("--port", type=int, default=8000, help="TCP port to listen on")
    serve.add_argument("--policy", default="best", metavar="NAME",
                       help=f"advice policy: {', '.join(p.value for p in PolicyName)} (default: best, which is "
                       f"{RECOMMENDED.value}: capacity reservation over time)")
    serve.add_argument("--tick-hz", type=positive_float, default=5.0,
                       help="density map and ETA recomputations per second")
    serve.add_argument("--replan-hz", type=positive_float, default=1.0 / REPLAN_EVERY_S,
                       help="re-plans of every client's exit per second (and at once on a hazard change); the "
                       "default is the cadence the simulations measured")
    serve.add_argument("--client-ttl", type=positive_float, default=10.0,
                       help="seconds until a silent client expires")
    add_step_cost_arguments(serve, beta=BETA, gamma=GAMMA)
    add_conf_arguments(serve, LOCALIZER_CONFS, what="localizer")
    serve.add_argument("--state", type=Path, default=None, metavar="DIR",
                       help="folder of the persistent state: keys.json (written on first start, mode 0600) and the "
                       "device database (default: $XDG_STATE_HOME/evac, else ~/.local/state/evac)")
    serve.add_argument("--keys", type=Path, default=None, metavar="FILE",
                       help="keys.json with the 'enrolment' and 'operator' keys to use instead of DIR/keys.json")
    serve.add_argument("--certfile", type=Path, default=None, metavar="FILE",
                       help="PEM certificate (chain): serve HTTPS and WSS (phones' browsers open the camera on "
                       "HTTPS pages only); needs --keyfile (default: plain HTTP)")
    serve.add_argument("--keyfile", type=Path, default=None, metavar="FILE", help="PEM private key of --certfile")
    serve.add_argument("--cors-origin", action="append", default=[], metavar="ORIGIN", dest="cors_origins",
                       help="a browser origin (e.g. https://app.example.org) whose pages may call the API; "
                       "repeatable (default: same origin only)")
    serve.add_argument("--token-ttl", type=positive_float, default=TOKEN_TTL_S, metavar="S",
                       help="lifetime of a device token from its enrolment, seconds")
    serve.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    """Serve until interrupted."""
    from evac.server.auth import default_state_dir
    from evac.server.launch import build_service, serve

    if args.backend != "ray" and (args.replicas is not None or args.ray_address is not None):
        raise EvacError("--replicas and --ray-address need --backend ray")
    resolve(args.policy)
    config = ServerConfig(floorplan=args.floorplan, map_dir=args.map, allow_leaks=args.allow_leaks,
                          workers=args.replicas or args.workers, policy=args.policy, tick_hz=args.tick_hz,
                          frame_budget_s=args.frame_budget,
                          replan_hz=args.replan_hz, client_ttl_s=args.client_ttl,
                          beta=args.beta, gamma=args.gamma, localizer=resolve_conf(args, LOCALIZER_CONFS),
                          backend=args.backend, ray_address=args.ray_address, pin_clients=not args.no_pinning,
                          state_dir=args.state or default_state_dir(), keys_file=args.keys, token_ttl_s=args.token_ttl,
                          certfile=args.certfile, keyfile=args.keyfile, cors_origins=tuple(args.cors_origins))
    serve(build_service(config), host=args.host, port=args.port)
    return 0
