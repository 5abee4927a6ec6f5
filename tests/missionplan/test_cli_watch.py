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
