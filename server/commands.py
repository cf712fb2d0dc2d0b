"""``evac serve`` and ``evac replay``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from server.config import ServerConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``serve`` and ``replay``."""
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

    replay = subparsers.add_parser("replay", help="stream recorded footage to a server as N simulated headsets",
                                   description="N simulated headsets stream footage (from `evac synth`) to a "
                                   "server concurrently and report latency, throughput, localized fraction, "
                                   "errors and route changes.")
    replay.add_argument("--server", required=True, help="server base URL, e.g. http://127.0.0.1:8000")
    replay.add_argument("--footage", type=Path, nargs="+", required=True, help="footage directories")
    replay.add_argument("--clients", type=int, default=1)
    replay.add_argument("--rate", type=float, default=5.0, help="messages per second per client")
    replay.add_argument("--mode", choices=["frames", "poses"], default="frames")
    replay.add_argument("--transport", choices=["ws", "http"], default="ws",
                        help="WebSocket /v1/stream or HTTP POST per message")
    replay.add_argument("--seconds", type=float, default=10.0)
    replay.add_argument("--json", type=Path, default=None, help="write the report here")
    replay.set_defaults(func=run_replay)


def run_serve(args: argparse.Namespace) -> int:
    """Serve until interrupted."""
    from server.launch import build_service, serve

    config = ServerConfig(floorplan=args.floorplan, map_dir=args.map, workers=args.workers,
                          tick_hz=args.tick_hz, client_ttl_s=args.client_ttl)
    serve(build_service(config), host=args.host, port=args.port)
    return 0


def run_replay(args: argparse.Namespace) -> int:
    """Replay and print the report."""
    from server.replay import ReplayConfig, replay

    report = replay(ReplayConfig(server=args.server, footage=args.footage, clients=args.clients, rate_hz=args.rate,
                                 mode=args.mode, transport=args.transport, seconds=args.seconds))
    text = json.dumps(report, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0 if report["errors_total"] == 0 else 1
