"""The CLI's words when an operator interrupts: what Ctrl-C left each vehicle with, and the
choice asked during a flight (hold, or return)."""

from __future__ import annotations

import sys

from .cliargs import err as _err, info as _info, warn as _warn


def print_results(results) -> bool:
    """One line per vehicle's upload; True when all succeeded."""
    from .vehicles.upload import format_result

    for r in results:
        _info("  " + format_result(r))
    return all(r.ok for r in results)


def interrupted_upload(exc) -> int:
    """Ctrl-C during an upload: say what each vehicle was left with."""
    print_results(exc.results)
    partial = [r for r in exc.results if r.error and "may now be partial" in r.error]
    done = [r for r in exc.results if r.ok]
    _info(f"{len(done)} of {len(exc.results)} vehicle(s) uploaded and verified before the interrupt")
    for r in partial:
        _warn(f"{r.vehicle} sysid {r.sysid}: its mission may be partial: upload it again before flying")
    _err("interrupted")
    return 130


def on_flight_interrupt(args, live):
    """What the operator chooses on Ctrl-C during a flight: every vehicle's state on screen, a
    warning naming those in the air, then --on-interrupt, else asked on a terminal, else hold."""
    from .vehicles.flight import format_vehicle_now

    def choose(now) -> str:
        if live is not None:
            live.finish()
        _info("")
        _info("interrupted; the vehicles now:")
        for v in now:
            _info("  " + format_vehicle_now(v))
        flying = [v for v in now if v.in_air]
        armed = [v for v in now if v.armed]
        if flying:
            _warn(f"{len(flying)} vehicle(s) in the air: {', '.join(f'{v.vehicle} sysid {v.sysid}' for v in flying)}")
        if not armed:
            return "hold"
        choice = args.on_interrupt
        if choice is None and sys.stdin.isatty():
            try:
                answer = input(f"return the {len(armed)} armed vehicle(s) to launch (RTL) [r], or leave "
                               "them as they are, holding [h]? [h] ").strip().lower()
            except EOFError:
                answer = ""
            choice = "rtl" if answer in ("r", "rtl", "return") else "hold"
        return choice or "hold"

    return choose


def interrupted_flight(exc) -> int:
    """After Ctrl-C during a flight and the choice: what was done, exit 130."""
    if exc.choice == "rtl":
        for r in exc.returns:
            _info(f"  {r.vehicle} sysid {r.sysid}: {r.text}" if r.ok
                  else f"  {r.vehicle} sysid {r.sysid}: NOT RETURNING: {r.text}")
        bad = [r for r in exc.returns if not r.ok]
        if bad:
            _warn(f"{len(bad)} vehicle(s) did not confirm the return: "
                  f"{', '.join(f'{r.vehicle} sysid {r.sysid}' for r in bad)}; take control of them")
        _info(f"told {len(exc.returns)} vehicle(s) to return to launch (RTL)")
    else:
        flying = [v for v in exc.now if v.armed]
        if flying:
            _warn(f"left as they are (holding or continuing their missions): "
                  f"{', '.join(f'{v.vehicle} sysid {v.sysid}' for v in flying)}")
    _err("interrupted")
    return 130
