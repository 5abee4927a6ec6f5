"""Fixtures shared by every test folder.

``demo_plan_dir``: the demo plan, planned once per test run and shared by the xdist workers.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path

import pytest


def _run_dir(tmp_path_factory) -> Path:
    """A folder of this test run that every xdist worker of it sees: the parent of the
    worker's base temp folder under xdist, the base temp folder itself without it."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def _digest(folder: Path) -> str:
    """A hash of the names and bytes of everything in ``folder``."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        h.update(str(p.relative_to(folder)).encode() + b"\0")
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="session")
def demo_plan_dir(tmp_path_factory) -> Path:
    """The output folder of ``missionplan plan --targets <the bundled demo targets> --out DIR
    --no-log``: the 1,000 demo targets, the default fleet (uav1..uav4), seed 0, with plan.json,
    plan.geojson, plan.png and each vehicle's .waypoints and .plan.

    Planned once per test run: the xdist workers take a file lock in the run's temp folder, and
    the first one plans while the others wait. The folder is shared, so a test reads it and never
    writes into it (copy what you change, write logs to ``tmp_path``); each worker checks at the
    end of the session that nothing in it changed."""
    from missionplan.cli import main
    from missionplan.demo import bundled_targets_path

    run_dir = _run_dir(tmp_path_factory)
    out = run_dir / "demo-plan"
    done = run_dir / "demo-plan.sha256"
    with open(run_dir / "demo-plan.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not done.exists():
                argv = ["plan", "--targets", str(bundled_targets_path()), "--out", str(out), "--no-log"]
                code = main(argv)
                assert code == 0, f"missionplan {' '.join(argv)} exited {code}"
                done.write_text(_digest(out))
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    digest = done.read_text()
    yield out
    assert _digest(out) == digest, (
        f"a test changed the shared demo plan in {out}: copy the files it changes instead")
