"""A plan's process: deferred modules, leaf imports, thread pools, the picture process, and
the same plan whichever way it was imported."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from missionplan import imports

pytestmark = pytest.mark.timeout(300)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def pkg(tmp_path, monkeypatch):
    """A package ``fakepkg`` whose every module's code logs its run into ``fakepkg_log``."""
    root = tmp_path / "fakepkg"
    (root / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "import builtins; builtins.fakepkg_log.append('fakepkg')\nfrom .sub import leaf\nVALUE = 42\n",
        "sub/__init__.py": "import builtins; builtins.fakepkg_log.append('fakepkg.sub')\nHEAVY = True\n",
        "sub/leaf.py": "import builtins; builtins.fakepkg_log.append('fakepkg.sub.leaf')\n"
                       "def answer():\n    return 7\n",
        "sub/needs_init.py": "from . import HEAVY\n",
        "lazy.py": "import builtins; builtins.fakepkg_log.append('fakepkg.lazy')\nNAME = 'lazy'\n"
                   "def helper():\n    return 'real'\n",
    }
    for name, text in files.items():
        (root / name).write_text(text)
    import builtins

    builtins.fakepkg_log = []
    monkeypatch.syspath_prepend(str(tmp_path))
    yield builtins.fakepkg_log
    for m in [m for m in sys.modules if m == "fakepkg" or m.startswith("fakepkg.")]:
        del sys.modules[m]
    del builtins.fakepkg_log


def test_a_leaf_imports_without_its_packages_init_until_a_name_of_it_is_read(pkg):
    leaf = imports.import_leaf("fakepkg.sub.leaf", skip=("fakepkg",))
    assert pkg == ["fakepkg.sub.leaf"] and leaf.answer() == 7
    assert imports.is_deferred("fakepkg") and imports.is_deferred("fakepkg.sub")
    import fakepkg
    import fakepkg.sub.leaf as again

    assert again is leaf and fakepkg.sub.leaf is leaf and pkg == ["fakepkg.sub.leaf"]
    assert fakepkg.VALUE == 42 and pkg == ["fakepkg.sub.leaf", "fakepkg"]
    assert not imports.is_deferred("fakepkg") and imports.is_deferred("fakepkg.sub")
    assert fakepkg.sub.HEAVY is True and pkg == ["fakepkg.sub.leaf", "fakepkg", "fakepkg.sub"]


def test_a_leaf_that_needs_a_name_of_its_package_runs_the_packages_init(pkg):
    mod = imports.import_leaf("fakepkg.sub.needs_init", skip=("fakepkg",))
    assert mod.HEAVY is True and pkg == ["fakepkg.sub"] and imports.is_deferred("fakepkg")


def test_a_deferred_module_runs_on_first_use_only(pkg):
    import fakepkg  # noqa: F401  (the parent, imported as defer needs)

    pkg.clear()
    imports.defer("fakepkg.lazy", helper=lambda: "ready")
    import fakepkg.lazy as lazy

    assert imports.is_deferred("fakepkg.lazy") and pkg == []
    assert lazy.helper() == "ready" and pkg == []          # a ready attribute does not load it
    assert lazy.NAME == "lazy" and pkg == ["fakepkg.lazy"]  # anything else does
    assert not imports.is_deferred("fakepkg.lazy") and lazy.helper() == "real"
    from fakepkg.lazy import NAME

    assert NAME == "lazy" and pkg == ["fakepkg.lazy"]


def test_thread_pools_get_the_idle_cores_and_leave_the_users_settings():
    env = {"MKL_NUM_THREADS": "3"}
    n = imports.limit_threads(env)
    cores = len(os.sched_getaffinity(0))
    assert 1 <= n <= cores
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == str(n)
    assert env["MKL_NUM_THREADS"] == "3"


def _digest(out: Path) -> str:
    plan = json.loads((out / "plan.json").read_text())
    plan.pop("timings_s", None)
    plan["inputs"]["targets"].pop("file", None)
    h = hashlib.sha256(json.dumps(plan, sort_keys=True).encode())
    for f in sorted(out.iterdir()):
        if f.suffix in (".waypoints", ".plan", ".geojson", ".png"):
            h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()


def test_a_plans_own_process_makes_the_plan_and_picture_of_an_ordinary_import(tmp_path):
    """``missionplan plan`` as a command (lean imports, thread pools sized, the picture drawn by
    a forked process) writes byte for byte what ``cli.main`` called inside this test writes."""
    from missionplan import cli

    csv = tmp_path / "geo.csv"
    assert cli.main(["demo-targets", "--out", str(csv)]) == 0
    assert cli.main(["plan", "--targets", str(csv), "--out", str(tmp_path / "here"), "--no-log"]) == 0
    probe = textwrap.dedent("""
        import sys
        from missionplan import cli, imports
        code = cli.main(sys.argv[1:])
        lean = [m for m in ("scipy.stats", "scipy.optimize", "sklearn.cluster", "sklearn.metrics", "ot")
                if imports.is_deferred(m)]
        print("LEAN", ",".join(lean))
        sys.exit(code)
        """)
    r = subprocess.run([sys.executable, "-c", probe, "plan", "--targets", str(csv), "--out",
                        str(tmp_path / "own"), "--no-log"], cwd=tmp_path, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "LEAN scipy.stats,scipy.optimize,sklearn.cluster,sklearn.metrics,ot\n" in r.stdout, r.stdout[-300:]
    assert (tmp_path / "own" / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _digest(tmp_path / "own") == _digest(tmp_path / "here")


def test_the_picture_process_draws_what_this_process_draws_and_a_dead_one_is_replaced(tmp_path):
    from missionplan.planning.fleet import default_fleet
    from missionplan.planning.pipeline import plan
    from missionplan.planning.plot import PictureWorker, render_plan
    from missionplan.planning.targets import read_targets
    from missionplan.demo import bundled_targets_path

    result = plan(read_targets(str(bundled_targets_path())), default_fleet(), seed=1)
    render_plan(result, tmp_path / "here.png")
    worker = PictureWorker.start()
    assert worker is not None
    try:
        worker.draw(result)(result, tmp_path / "there.png")
        assert (tmp_path / "there.png").read_bytes() == (tmp_path / "here.png").read_bytes()
        worker._process.kill()
        worker._process.join()
        worker.draw(result)(result, tmp_path / "again.png")     # drawn here instead
        assert (tmp_path / "again.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    finally:
        worker.close()
