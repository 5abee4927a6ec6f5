"""The live progress display: plain lines off a terminal, an in-place block on one."""

import io

from missionplan.console import VehicleProgress
from missionplan.run import Run, RunVehicle, VehicleRow

UAV1, UAV2 = RunVehicle("uav1", 1), RunVehicle("uav2", 2)


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def test_plain_lines_show_new_reasons_not_every_count_and_flying_at_most_every_period():
    buf, clock = io.StringIO(), Clock()
    vp = VehicleProgress([UAV1, UAV2], stream=buf, tty=False, clock=clock, plain_every_s=10.0)
    for i in range(5):
        clock.t += 1
        vp(UAV1, f"waiting to be ready ({i} s): PreArm: Need Position Estimate")
    vp(UAV1, "waiting to be ready (6 s): PreArm: Gyros inconsistent")
    vp(UAV2, "waiting to be ready (6 s): PreArm: Gyros inconsistent")
    for i in range(30):
        clock.t += 1
        vp(UAV1, f"flying: item 2, {100 - i} m from the pose")
    lines = buf.getvalue().splitlines()
    assert lines[:3] == ["  uav1 sysid 1: waiting to be ready (0 s): PreArm: Need Position Estimate",
                         "  uav1 sysid 1: waiting to be ready (6 s): PreArm: Gyros inconsistent",
                         "  uav2 sysid 2: waiting to be ready (6 s): PreArm: Gyros inconsistent"]
    flying = [x for x in lines if "flying" in x]
    assert flying[0].endswith("100 m from the pose") and 3 <= len(flying) <= 4


def test_terminal_block_is_redrawn_in_place():
    buf, clock = io.StringIO(), Clock()
    vp = VehicleProgress([UAV1, UAV2], stream=buf, tty=True, clock=clock, refresh_s=0.2)
    vp(UAV1, "arming")
    clock.t += 0.1
    vp(UAV2, "arming")                   # within the refresh period: not drawn yet
    clock.t += 0.2
    vp(UAV2, "flying: item 2, 5.0 m from the pose")
    vp.finish()
    out = buf.getvalue()
    assert out.count("\x1b[2F") == 2                 # moved back over the two lines, twice
    last = out.rsplit("\x1b[2F", 1)[1]
    assert "uav1 sysid 1  arming" in last and "uav2 sysid 2  flying: item 2, 5.0 m" in last


def test_stage_progress_rewrites_one_line_and_only_on_a_terminal():
    import missionplan.console as c
    from missionplan.planning.fleet import default_fleet
    from missionplan.planning.pipeline import plan
    from missionplan.planning.targets import read_targets
    from missionplan.demo import bundled_targets_path

    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert c.StageProgress.for_terminal(io.StringIO()) is None
    buf = Tty()
    sp = c.StageProgress.for_terminal(buf)
    plan(read_targets(str(bundled_targets_path())), default_fleet(), progress=sp)
    sp.done()
    out = buf.getvalue()
    stages = [s for s in out.split("\r\x1b[2K") if s]
    assert [s.split(" ... ")[0].strip().split()[0] for s in stages] == ["clustering", "matching", "assigning"]
    assert "clustering 1,000 targets" in out and out.endswith("\r\x1b[2K")


def test_vehicles_of_one_sysid_on_two_links_have_a_line_each():
    from missionplan.types import Mission

    buf, clock = io.StringIO(), Clock()
    ms = [Mission("a1", 1, "px4", (), 0.0, 0.0), Mission("b1", 1, "px4", (), 0.0, 0.0),
          Mission("a2", 2, "px4", (), 0.0, 0.0)]
    run = Run.of([VehicleRow("a1", 1, "north"), VehicleRow("b1", 1, "south"), VehicleRow("a2", 2, "north")])
    a1, b1, a2 = run.vehicles
    vp = VehicleProgress(run.vehicles, stream=buf, tty=True, clock=clock, refresh_s=0.0)
    vp(b1, "arming")
    vp(a1, "flying: item 2, 5.0 m from the pose")
    vp.finish()
    last = buf.getvalue().rsplit("\x1b[3F", 1)[1].splitlines()
    assert [line.replace("\x1b[2K", "").split()[:2] for line in last] == [["a1", "north:1"], ["b1", "south:1"],
                                                                          ["a2", "north:2"]]
    assert "arming" in last[1] and "flying" in last[0] and "waiting" in last[2]
    plain = io.StringIO()
    a1, b1 = Run.of(ms[:2]).vehicles                    # one link: no labels, the sysid
    vp = VehicleProgress([a1, b1], stream=plain, tty=False)
    vp(a1, "arming")
    vp(b1, "arming")
    assert plain.getvalue().splitlines() == ["  a1 sysid 1: arming", "  b1 sysid 1: arming"]


def test_lines_printed_after_finish_are_never_overwritten_by_a_later_block():
    buf, clock = io.StringIO(), Clock()
    vp = VehicleProgress([UAV1, UAV2], stream=buf, tty=True, clock=clock, refresh_s=0.2)
    vp(UAV1, "uploading 3/6")
    clock.t += 1
    vp(UAV2, "uploading 5/6")
    vp.finish()
    buf.write("  uav1 sysid 1: ok, 6 items, verified\n  uav2 sysid 2: ok, 6 items, verified\n")
    clock.t += 1
    vp(UAV1, "waiting to be ready (3 s)")
    after = buf.getvalue().split("verified\n")[-1]
    assert "\x1b[" in after and "F" not in after.split("\x1b[2K")[0], repr(after)   # no cursor-up first
    clock.t += 1
    vp(UAV2, "armed")
    vp.finish()
    tail = buf.getvalue().split("verified\n")[-1]
    assert tail.count("\x1b[2F") == 2 and tail.rstrip().endswith("armed")   # this block redrawn in place
