"""The command line's argument types and shared flags: each value checked where argparse reads
it (a one-line ``missionplan: error:`` with exit 2), each group of flags defined once for every
command that takes it. Standard library only, like the start-up path of :mod:`missionplan.cli`."""

from __future__ import annotations

import argparse
import sys

PROG = "missionplan"


def err(msg: str) -> None:
    """The one error line: ``missionplan: error: ...`` on stderr."""
    print(f"{PROG}: error: {msg}", file=sys.stderr)


def warn(msg: str) -> None:
    print(f"{PROG}: warning: {msg}", file=sys.stderr)


def info(msg: str) -> None:
    print(msg, flush=True)


def whole_number(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def seed(text: str) -> int:
    v = whole_number(text)
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"must be a whole number in 0..{2**32 - 1}, got {text}")
    return v


def sysid(text: str) -> int:
    v = whole_number(text)
    if not 1 <= v <= 254:
        raise argparse.ArgumentTypeError(f"must be in 1..254, got {text}")
    return v


def positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def count(text: str) -> int:
    v = whole_number(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return v


def add_type_flag(p, what: str) -> None:
    p.add_argument("--type", choices=["mission", "fence", "rally"], default="mission",
                   help=f"what to {what}: the mission (default), the fence or the rally points")


def add_terrain_flags(p) -> None:
    p.add_argument("--terrain", metavar="DEM", help="the ground: a GeoTIFF DEM in any CRS or SRTM .hgt "
                   "tile(s), a file or a folder (heights above the EGM96 geoid unless it says otherwise)")
    p.add_argument("--altitude-frame", choices=["terrain", "amsl", "relative"],
                   help="mission altitudes over a DEM (default terrain on ArduPilot, amsl on PX4)")


def add_airspace_flags(p) -> None:
    p.add_argument("--airspace", metavar="FILE",
                   help="zones to plan around: a GeoJSON FeatureCollection (inclusion/exclusion polygons and "
                        "circles, rally points, max_alt_m, margin_m) or a QGroundControl .plan (geoFence, "
                        "rallyPoints)")
    p.add_argument("--margin-m", type=non_negative, metavar="M",
                   help="distance poses and transit keep from every zone edge (default: the file's, else 2)")


def non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def add_log_flags(p) -> None:
    p.add_argument("--log", metavar="PATH", help="MCAP log to write (default logs/<UTC time>-<command>.mcap)")
    p.add_argument("--no-log", action="store_true", help="do not record an MCAP log")


def add_link_flags(p) -> None:
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key: a file with 32 raw bytes, or a passphrase (hashed as MAVProxy does)")
    p.add_argument("--heartbeat-timeout-s", type=positive, default=10.0, metavar="S",
                   help="how long to wait for a vehicle's HEARTBEAT (default 10)")


# --sitl px4's default speed-up and what was measured (bench/bench_px4_speedup.py: demo plan, 4 PX4
# v1.16 SIH instances, 2 cores, 3 runs each; the table is in docs/REFERENCE.md); sitl/bridge.py
# holds the default itself.
PX4_SPEEDUP_HELP = ("--sitl px4: the fastest speed-up measured that flew the 4-vehicle demo plan 3 times "
                    "out of 3 on 2 shared cores, PX4 v1.16 SIH; measured: 1, 2, 5, 10 and 20 each 3/3 "
                    "(PX4 SIH runs in lock-step: 4 instances on 2 cores reach about 5 times real time "
                    "whatever the factor above 5); see docs/REFERENCE.md")


def add_flight_flags(p, *, speedup_default: float, per_kind: bool = False) -> None:
    """``per_kind``: ``--speedup`` defaults to None, the caller's per-mode default (fly: 20 for
    --sim and --sitl ardupilot, ``sitl.bridge.DEFAULT_SPEEDUP`` for --sitl px4)."""
    p.add_argument("--on-interrupt", choices=["hold", "rtl"],
                   help="on Ctrl-C with vehicles armed: 'hold' leaves them as they are, 'rtl' tells them "
                        "to return to launch (default: asked on a terminal, else hold)")
    if per_kind:
        from sitl.bridge import DEFAULT_SPEEDUP

        p.add_argument("--speedup", type=positive, default=None,
                       help=f"simulation speed-up (default {speedup_default:g} for --sim and --sitl ardupilot; "
                            f"{DEFAULT_SPEEDUP['px4']:g} for {PX4_SPEEDUP_HELP})")
    else:
        p.add_argument("--speedup", type=positive, default=speedup_default,
                       help=f"simulation speed-up for --sim and --sitl (default {speedup_default:g})")
    p.add_argument("--timeout-s", type=positive, default=300.0,
                   help="per vehicle: seconds from arming to holding the pose (default 300)")
    p.add_argument("--ready-timeout-s", type=positive, default=120.0, metavar="S",
                   help="per vehicle: vehicle seconds to wait for the autopilot to be ready to arm "
                        "(default 120)")
    p.add_argument("--link-timeout-s", type=positive, default=None, metavar="S",
                   help="per vehicle: wall seconds of silence before it counts as lost (default 5; "
                        "30 with --sitl: a SITL starved of CPU stops, its clock with it)")


class Parser(argparse.ArgumentParser):
    """argparse with the one documented error line, ``missionplan: error: <message>`` (exit 2),
    and where to look next instead of the usage block."""

    def error(self, message: str):
        self.exit(2, f"{PROG}: error: {' '.join(str(message).split())} (see {self.prog} --help)\n")
