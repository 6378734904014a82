"""Command-line options every bridge shares, and the glue that runs one."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import Optional

from .client import Mapping, Runner, RunnerOptions, Source


def addr(text: str) -> tuple:
    """`host:port` (IPv6 as `[::1]:7700`)."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: expected host:port")
    return (host.strip("[]"), int(port))


def parser(prog: str, description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--connect", type=addr, default=("127.0.0.1", 7700), help="cellguard skeleton port (host:port)")
    ap.add_argument("--depth", type=addr, default=None, help="cellguard depth port; send depth frames too")
    ap.add_argument("--camera-id", required=True, help="the [[cameras]] id in cellguard's config")
    ap.add_argument(
        "--latency-ms", type=float, default=0.0,
        help="known delay from exposure to the tracker's output, subtracted from t_capture_ns",
    )
    ap.add_argument("--stall-timeout-ms", type=float, default=500.0, help="no frame this long = stalled (heartbeats only)")
    ap.add_argument("--stall-exit-s", type=float, default=30.0, help="stalled this long = exit 3 (systemd restarts)")
    ap.add_argument("--fixture", default=None, help="replay a fixture file instead of the device (tests, commissioning)")
    ap.add_argument("--speed", type=float, default=1.0, help="fixture replay speed")
    ap.add_argument("--log-level", default="info")
    return ap


def options(args: argparse.Namespace, sender: str) -> RunnerOptions:
    # The token comes from the environment (systemd `EnvironmentFile=`), never the command
    # line, where every local user could read it in the process list.
    return RunnerOptions(
        camera_id=args.camera_id,
        connect=args.connect,
        depth_connect=args.depth,
        token=os.environ.get("CELLGUARD_SENSOR_TOKEN") or None,
        sender=sender,
        stall_timeout_s=args.stall_timeout_ms / 1e3,
        stall_exit_s=args.stall_exit_s,
        latency_ms=args.latency_ms,
    )


def setup_logging(level: str) -> None:
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def run(args: argparse.Namespace, sender: str, source: Source, mapping: Mapping) -> int:
    runner = Runner(options(args, sender), source, mapping)
    try:
        return runner.run()
    except KeyboardInterrupt:
        return 0
    finally:
        runner.close()
        logging.getLogger("cellguard_bridges").info(
            "sent %d frames, %d heartbeats, dropped %d", runner.frames_sent, runner.heartbeats_sent, runner.frames_dropped
        )


def fixture_or(args: argparse.Namespace, device: Optional[Source]) -> Source:
    from .fixture import FileSource

    if args.fixture:
        return FileSource(args.fixture, speed=args.speed)
    assert device is not None
    return device
