"""The flight's report lines and its arrival table (what ``fly`` prints)."""

from __future__ import annotations

from .flight import FlightResult


NONE = "\u2013"      # an en dash: where a value does not exist


def _num(value: float | None, fmt: str) -> str:
    return NONE if value is None else format(value, fmt)


def format_flight(r: FlightResult) -> str:
    if r.ok:
        gim = (f", gimbal error {r.gimbal_error_deg:+.2f} deg" if r.gimbal_error_deg is not None else "")
        note = f" ({r.note})" if r.note else ""
        return (f"  {r.vehicle} sysid {r.sysid}: holding pose after {r.elapsed_s:.1f} s, position error "
                f"{_num(r.position_error_m, '.2f')} m, altitude error {_num(r.alt_error_m, '+.2f')} m, "
                f"heading error {_num(r.heading_error_deg, '+.2f')} deg{gim}{note}")
    return f"  FAILED: {r.error}"


def arrival_table(missions, uploads, flights) -> str:
    """One row per vehicle: profile, upload outcome, flight outcome and the pose errors (by
    vehicle name: a sysid names a vehicle only within its link); "\u2013" where a value does not
    exist (not flown, never armed, no gimbal)."""
    flown = {r.vehicle: r for r in flights}
    rows = [("vehicle", "sysid", "autopilot", "upload", "flight", "pos err m", "alt err m", "yaw err deg",
             "gimbal err deg", "ready s", "time s")]
    for m, u in zip(missions, uploads):
        f = flown.get(m.vehicle)
        up = f"ok, {u.items} items{'' if u.verified else ', unverified'}" if u.ok else "FAILED"
        if f is None:
            fl, pos, alt, yaw, gim, rdy, t = "not flown", NONE, NONE, NONE, NONE, NONE, NONE
        else:
            fl = "holding pose" if f.ok else f"FAILED ({f.state})"
            pos = _num(f.position_error_m, ".2f")
            alt = _num(f.alt_error_m, "+.2f")
            yaw = _num(f.heading_error_deg, "+.2f")
            gim = (f"{f.gimbal_error_deg:+.2f}" if f.gimbal_error_deg is not None
                   else ("no telemetry" if f.ok and f.note and "gimbal" in f.note else NONE))
            rdy = _num(f.ready_after_s, ".0f")
            t = f"{f.elapsed_s:.1f}"
        rows.append((m.vehicle, str(m.sysid), m.autopilot, up, fl, pos, alt, yaw, gim, rdy, t))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i < 5 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     .rstrip() for r in rows)
