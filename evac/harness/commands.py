"""``evac demo`` (the main job on bundled data) and ``evac replay`` (simulated devices against a server)."""

from __future__ import annotations

import argparse
from pathlib import Path

from evac.core.arguments import (add_json_switch, add_quiet_argument, add_report_argument, positive_float, print_result,
                                 random_seed, subcommand_group, write_json)
from evac.floorplan.bundled import names as bundled_names


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``demo``, ``replay`` and ``bench soak``."""
    parser = subparsers.add_parser(
        "demo", help="the main job on bundled data: routing picture, then the live server with streaming clients",
        description="The routing picture on a bundled floor (congestion-aware against distance-only routes), then "
        "the live system: sample map, server, headsets streaming frames and a crowd streaming poses.")
    floors = ", ".join(bundled_names())
    parser.add_argument("--floor", default="school", metavar="NAME", help=f"bundled floorplan ({floors})")
    parser.add_argument("--people", type=int, default=300, help="crowd size of the routing picture")
    parser.add_argument("--seed", type=random_seed, default=0, help="random seed of the crowd")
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
                        help="the server's keys.json (DIR/keys.json of `evac serve --state DIR`): the headsets enrol "
                        "with its enrolment key (default: none sent, which an evac server refuses with 401)")
    replay.add_argument("--max-in-flight", type=int, metavar="N",
                        help="unanswered frames beyond which a headset skips a frame (default: send every frame; "
                        "the server answers superseded ones as dropped)")
    add_report_argument(replay, help="also write the report as JSON to this file")
    add_json_switch(replay, help="print the report as JSON on stdout", path_alias=True)
    add_quiet_argument(replay, help="accepted like on every long command (replay draws no progress bars)")
    replay.set_defaults(func=run_replay)

    soak = subcommand_group(subparsers, "bench", help="benchmarks").add_parser(
        "soak", help="a long run of pose and frame clients against one server: memory growth and latency",
        description="Starts `evac serve` on a bundled floor's sample map, streams poses from a crowd and frames from "
        "a few headsets for --seconds, samples the server's resident memory every 10 s and reports its growth "
        "after the warm-up and both replays' latency percentiles. A benchmark: it takes as long as asked.")
    soak.add_argument("--seconds", type=positive_float, default=1800.0, help="streaming time (s)")
    soak.add_argument("--pose-clients", type=int, default=200, help="devices streaming poses")
    soak.add_argument("--frame-clients", type=int, default=2, help="headsets streaming camera frames")
    soak.add_argument("--pose-rate", type=positive_float, default=5.0, help="poses per second per device")
    soak.add_argument("--frame-rate", type=positive_float, default=2.0, help="frames per second per headset")
    soak.add_argument("--transport", choices=["ws", "http"], default="ws", help="WebSocket or HTTP for all clients")
    soak.add_argument("--warmup", type=positive_float, default=60.0,
                      help="memory growth is measured from this many seconds into the run")
    add_report_argument(soak, help="also write the report as JSON to this file")
    add_json_switch(soak, help="print the report as JSON on stdout")
    add_quiet_argument(soak)
    soak.set_defaults(func=run_soak)


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo (imported here: the registry stays light)."""
    from evac.harness.demo import run

    return run(args)


def run_replay(args: argparse.Namespace) -> int:
    """Replay and print the report (replay draws no progress bars: ``--quiet`` changes nothing)."""
    from evac.core.keys import read_keys
    from evac.harness.replay import ReplayConfig, replay

    key = read_keys(args.keys).enrolment if args.keys is not None else None
    report = replay(ReplayConfig(server=args.server, footage=args.footage, clients=args.clients, rate_hz=args.rate,
                                 mode=args.mode, transport=args.transport, seconds=args.seconds, enrolment_key=key,
                                 max_frames_in_flight=args.max_in_flight, prior=not args.no_prior))
    if args.report is not None:
        write_json(args.report, report)
    print_result(report, as_json=args.json)
    return 0 if report["errors_total"] == 0 else 1


def run_soak(args: argparse.Namespace) -> int:
    """Soak and print the report (without the memory samples unless --json)."""
    from evac.harness.soak import SoakConfig, run_soak as soak

    report = soak(SoakConfig(seconds=args.seconds, pose_clients=args.pose_clients, frame_clients=args.frame_clients,
                             pose_rate_hz=args.pose_rate, frame_rate_hz=args.frame_rate, transport=args.transport,
                             warmup_s=args.warmup, progress=not args.quiet))
    if args.report is not None:
        write_json(args.report, report)
    summary = {**report, "server_rss": {k: v for k, v in report["server_rss"].items() if k != "samples_mb"},
               **{kind: {k: v for k, v in report[kind].items() if k != "server_rss_mb"} for kind in ("poses", "frames")}}
    print_result(report if args.json else summary, as_json=args.json)
    return 0
