"""``evac demo`` (the main job on bundled data) and ``evac replay`` (simulated devices against a server)."""

from __future__ import annotations

import argparse
from pathlib import Path

from evac.core.arguments import add_json_switch, add_quiet_argument, add_report_argument, print_result, write_json
from evac.floorplan.bundled import names as bundled_names


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``demo`` and ``replay``."""
    parser = subparsers.add_parser(
        "demo", help="the main job on bundled data: routing picture, then the live server with streaming clients",
        description="The routing picture on a bundled floor (congestion-aware against distance-only routes), then "
        "the live system: sample map, server, headsets streaming frames and a crowd streaming poses.")
    floors = ", ".join(bundled_names())
    parser.add_argument("--floor", default="school", metavar="NAME", help=f"bundled floorplan ({floors})")
    parser.add_argument("--people", type=int, default=300, help="crowd size of the routing picture")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the crowd")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR", help="output folder")
    parser.add_argument("--routing-only", action="store_true",
                        help="only the routing picture, without the live server part (sample map, server, "
                        "headsets and a crowd streaming)")
    parser.add_argument("--server-floor", default="small", metavar="NAME",
                        help=f"bundled floorplan of the server part ({floors})")
    parser.add_argument("--headsets", type=int, default=3, help="headsets streaming frames")
    parser.add_argument("--crowd", type=int, default=100, help="people streaming poses")
    parser.add_argument("--seconds", type=float, default=20.0, help="streaming time (s)")
    add_quiet_argument(parser)
    parser.set_defaults(func=run_demo)

    replay = subparsers.add_parser("replay", help="stream recorded footage to a server as N simulated headsets",
                                   description="N simulated headsets stream footage (from `evac synth`) to a "
                                   "server concurrently and report latency, throughput, localized fraction, "
                                   "errors and route changes. Exit code 1 when any message failed.")
    replay.add_argument("--server", required=True, metavar="URL", help="server base URL, e.g. http://127.0.0.1:8000")
    replay.add_argument("--footage", type=Path, nargs="+", required=True, metavar="DIR",
                        help="footage directories (headsets take them in turn)")
    replay.add_argument("--clients", type=int, default=1, help="simulated headsets")
    replay.add_argument("--rate", type=float, default=5.0, help="messages per second per client")
    replay.add_argument("--mode", choices=["frames", "poses"], default="frames",
                        help="frames: camera frames with device poses; poses: floorplan-frame poses")
    replay.add_argument("--transport", choices=["ws", "http"], default="ws",
                        help="WebSocket /v1/stream or HTTP POST per message")
    replay.add_argument("--seconds", type=float, default=10.0, help="streaming time (s)")
    replay.add_argument("--no-prior", action="store_true",
                        help="frames without the headset's prior (its last pose reply): only the worker that "
                        "served the previous frame can track them")
    replay.add_argument("--keys", type=Path, metavar="FILE",
                        help='keys file {"enrolment": ...} of a server that requires an enrolment key to register '
                        "(default: register without one)")
    replay.add_argument("--max-in-flight", type=int, metavar="N",
                        help="unanswered frames beyond which a headset skips a frame (default: send every frame; "
                        "the server answers superseded ones as dropped)")
    add_report_argument(replay, help="also write the report as JSON to this file")
    add_json_switch(replay, help="print the report as JSON on stdout", path_alias=True)
    add_quiet_argument(replay, help="accepted like on every long command (replay draws no progress bars)")
    replay.set_defaults(func=run_replay)


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo (imported here: the registry stays light)."""
    from evac.harness.demo import run

    return run(args)


def run_replay(args: argparse.Namespace) -> int:
    """Replay and print the report (replay draws no progress bars: ``--quiet`` changes nothing)."""
    from evac.client import enrolment_key
    from evac.harness.replay import ReplayConfig, replay

    key = enrolment_key(args.keys) if args.keys is not None else None
    report = replay(ReplayConfig(server=args.server, footage=args.footage, clients=args.clients, rate_hz=args.rate,
                                 mode=args.mode, transport=args.transport, seconds=args.seconds, enrolment_key=key,
                                 max_frames_in_flight=args.max_in_flight, prior=not args.no_prior))
    if args.report is not None:
        write_json(args.report, report)
    print_result(report, as_json=args.json)
    return 0 if report["errors_total"] == 0 else 1
