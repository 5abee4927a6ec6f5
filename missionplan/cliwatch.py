"""The CLI's watch after the arrival (``fly``): its flags, the options made from them and the
lines it prints (``watching`` does the work)."""

from __future__ import annotations

from .cliargs import info as _info, non_negative, positive, warn as _warn


def add_watch_flags(p) -> None:
    g = p.add_argument_group("watching after the arrival (a vehicle lost: re-plan the survivors)")
    g.add_argument("--watch-s", type=non_negative, metavar="S",
                   help="watch the fleet S seconds after every vehicle holds its pose (0: end once they hold; "
                        "default: until every vehicle has landed, or Ctrl-C)")
    g.add_argument("--on-loss", choices=["replan", "hold"], default="replan",
                   help="a vehicle lost while watched: re-plan the survivors and fly them to their new poses "
                        "(replan, the default), or leave them where they are (hold)")
    g.add_argument("--lost-after-s", type=positive, default=3.0, metavar="S",
                   help="a vehicle whose heartbeats stop for S wall seconds is lost (default 3)")
    g.add_argument("--battery-reserve-pct", type=positive, metavar="P",
                   help="a vehicle whose battery reports less than P %% remaining is lost (default: not checked)")
    g.add_argument("--targets", dest="replan_targets", metavar="CSV",
                   help="the targets to re-plan the survivors over (default: the plan's own targets file, "
                        "unchanged)")


def watch_options(args, plan, deployment):
    """The ``watching.WatchOptions`` of ``fly``'s flags (None: --watch-s 0, no watch)."""
    if args.watch_s is not None and args.watch_s == 0:
        return None
    from .vehicles.watch import WatchSettings
    from .watching import ReplanInputs, WatchOptions

    from .errors import InputError

    inputs, on_loss = None, args.on_loss
    if on_loss == "replan":
        try:
            inputs = ReplanInputs.from_plan(plan, deployment, where=args.plan, targets_path=args.replan_targets)
        except InputError as exc:
            if args.replan_targets:
                raise
            # the plan flies without its targets; a loss then leaves the survivors holding, said now
            _warn(f"{exc}: on a loss the survivors will hold their poses")
            on_loss = "hold"

    def started(names) -> None:
        _info(f"{len(names)} vehicle(s) holding their poses: {', '.join(names)}")

    return WatchOptions(on_loss=on_loss, watch_s=args.watch_s or None, replan_from=inputs,
                        settings=WatchSettings(lost_after_s=args.lost_after_s,
                                               battery_reserve_pct=args.battery_reserve_pct),
                        on_start=started, say=_info)


def print_watch(report) -> bool:
    """The watch's lines after the arrival table; True when every re-task arrived."""
    if report is None:
        return True
    _info("")
    for line in report.lines():
        _info(line)
    for r in report.retasks:
        if not r.ok:
            _warn(f"re-task after the loss of {', '.join(r.replan.lost)}: not every survivor reached its new pose")
    return report.ok
