"""``evac demo`` (the main job on bundled data) and ``evac replay`` (simulated devices against a server)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path



def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``demo`` and ``replay``."""
    parser = subparsers.add_parser("demo", description="The routing picture on a bundled floor (congestion-aware against distance-only routes), then the "
                                   "live system: sample map, server, headsets streaming frames and a crowd streaming poses.",
                                   help="the main job on bundled data: routing picture, then the live server with streaming clients")
    parser.add_argument("--floor", default="school", help="bundled floorplan (default: school)")
    parser.add_argument("--people", type=int, default=300, help="crowd size (default: 300)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the crowd")
    parser.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    parser.add_argument("--routing-only", action="store_true",
                        help="only the routing picture, without the live server part (sample map, server, "
                        "headsets and a crowd streaming)")
    parser.add_argument("--server-floor", default="small", help="bundled floor of the server part (default: small)")
    parser.add_argument("--headsets", type=int, default=3, help="headsets streaming frames (default: 3)")
    parser.add_argument("--crowd", type=int, default=100, help="people streaming poses (default: 100)")
    parser.add_argument("--seconds", type=float, default=20.0, help="streaming time (default: 20)")
    parser.set_defaults(func=run_demo)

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


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo (imported here: the registry stays light)."""
    from evac.harness.demo import run

    return run(args)


def run_replay(args: argparse.Namespace) -> int:
    """Replay and print the report."""
    from evac.harness.replay import ReplayConfig, replay

    report = replay(ReplayConfig(server=args.server, footage=args.footage, clients=args.clients, rate_hz=args.rate,
                                 mode=args.mode, transport=args.transport, seconds=args.seconds))
    text = json.dumps(report, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0 if report["errors_total"] == 0 else 1
