"""fly's watch flags: the options they make, the targets a re-plan needs, and a short watch on
the simulated fleet from the command line."""

import json
import shutil

import pytest

from missionplan.cli import build_parser, main
from missionplan.cliwatch import watch_options
from missionplan.errors import InputError
from missionplan.planning.planfile import read_plan


def _args(plan_json, *extra):
    return build_parser().parse_args(["fly", str(plan_json), "--sim", *extra])


def test_watch_flags_make_the_options(demo_plan_dir):
    plan_json = demo_plan_dir / "plan.json"
    plan, dep = read_plan(plan_json)
    assert watch_options(_args(plan_json, "--watch-s", "0"), plan, dep) is None
    o = watch_options(_args(plan_json, "--watch-s", "30", "--lost-after-s", "5", "--battery-reserve-pct", "25"),
                      plan, dep)
    assert (o.on_loss, o.watch_s, o.settings.lost_after_s, o.settings.battery_reserve_pct) == ("replan", 30.0, 5.0, 25.0)
    assert [v.name for v in o.replan_from.fleet.vehicles] == [p.name for p in dep.poses]
    assert len(o.replan_from.targets) == plan["inputs"]["targets"]["count"]
    assert watch_options(_args(plan_json), plan, dep).watch_s is None          # until landed or Ctrl-C
    assert watch_options(_args(plan_json, "--on-loss", "hold"), plan, dep).replan_from is None


def test_a_plan_without_its_targets_holds_on_a_loss_and_says_so(demo_plan_dir, tmp_path, capsys):
    plan = json.loads((demo_plan_dir / "plan.json").read_text())
    plan["inputs"]["targets"]["file"] = str(tmp_path / "gone.csv")
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    plan, dep = read_plan(tmp_path / "plan.json")
    o = watch_options(_args(tmp_path / "plan.json"), plan, dep)
    assert o.on_loss == "hold" and o.replan_from is None
    assert "re-planning needs the plan's targets file" in capsys.readouterr().err
    with pytest.raises(InputError, match="gone.csv|not there|targets"):
        watch_options(_args(tmp_path / "plan.json", "--targets", str(tmp_path / "gone.csv")), plan, dep)


def test_a_changed_targets_file_is_not_replanned_over(demo_plan_dir, tmp_path, capsys):
    plan = json.loads((demo_plan_dir / "plan.json").read_text())
    csv = tmp_path / "geo.csv"
    shutil.copy(plan["inputs"]["targets"]["file"], csv)
    with open(csv, "a") as f:
        f.write("extra,33.66,-117.85\n")
    plan["inputs"]["targets"]["file"] = str(csv)
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    plan, dep = read_plan(tmp_path / "plan.json")
    assert watch_options(_args(tmp_path / "plan.json"), plan, dep).on_loss == "hold"
    assert "changed since the plan was made" in capsys.readouterr().err


@pytest.mark.slow
def test_fly_watches_for_the_time_given_then_ends(demo_plan_dir, tmp_path, capsys):
    code = main(["fly", str(demo_plan_dir / "plan.json"), "--sim", "--speedup", "40", "--watch-s", "1",
                 "--log", str(tmp_path / "fly.mcap")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "4 vehicle(s) holding their poses" in out and "watch ended (time): 4 vehicle(s) watched, 0 lost" in out


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_ctrl_c_ends_the_watch_and_rtl_returns_the_fleet(demo_plan_dir, tmp_path):
    """Without --watch-s the fleet is watched until Ctrl-C: then the operator's choice (here
    --on-interrupt rtl, no terminal), the returns, the watch's lines, exit 0."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from missionplan.log.reader import read_log

    repo = Path(__file__).resolve().parents[2]
    log = tmp_path / "fly.mcap"
    argv = [sys.executable, "-m", "missionplan.cli", "fly", str(demo_plan_dir / "plan.json"), "--sim",
            "--speedup", "40", "--log", str(log), "--on-interrupt", "rtl"]
    p = subprocess.Popen(argv, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(repo)))
    seen = []
    try:
        for line in p.stdout:
            seen.append(line)
            if "holding their poses" in line:
                break
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    out = "".join(seen) + out
    assert p.returncode == 0, out + err
    assert "interrupted; the vehicles now:" in out and "watch ended (stopped: rtl)" in out, out
    rec = read_log(log)
    for sysid in (1, 2, 3, 4):
        assert any(f.msg_name == "COMMAND_LONG" and f.fields.get("command") == 20 for f in rec.frames(sysid, "tx"))
    assert rec.messages["/run/watch_ended"][-1].data["ended"] == "stopped: rtl"
