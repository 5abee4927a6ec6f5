import time
from pymavlink import mavutil
M = mavutil.mavlink

def scen(link, vehicle):
    link.heartbeat()
    b = link.wait_booted(vehicle)
    link.request_streams(5.0)
    ok = link.set_mode(4, vehicle)
    out = [f"booted {b} guided {ok}"]
    t0 = time.monotonic()
    while time.monotonic() - t0 < 6:
        r = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out.append(f"{time.monotonic()-link.t0:.2f} arm -> {r}")
        if r == 0:
            break
        link.pump_for(0.2)
    link.pump_for(0.3)
    for t, m in link.log:
        ty = m.get_type()
        if ty in ("STATUSTEXT",) or (ty == "HEARTBEAT"):
            out.append(f"{t:.2f} {ty} " + (m.text if ty == "STATUSTEXT" else f"mode {m.custom_mode} base {m.base_mode}"))
    return out

def test_dbg(run_on):
    out = run_on(scen, never_ready=True)
    open("/tmp/probe/dbg.txt", "w").write("\n".join(out))
