"""PX4 SIH at each speed-up: does ``missionplan fly --sitl px4`` fly the demo plan, and why not.

For every speed-up S (default 1, 2, 5, 10, 20) it runs, ``--runs`` times (default 3),

    missionplan fly <demo plan.json> --sitl px4 --sitl-bin BIN --speedup S --timeout-s 150 --watch-s 0

with the demo plan (``missionplan plan`` of the bundled 1,000 targets, the default fleet of 4,
seed 0; or ``--plan``), each run in a fresh loopback-only network namespace (``unshare -n``:
SITL binds every address; needs root) and holding the machine-wide PX4 turn the tests take
(an flock on ``/tmp/missionplan-px4-sitl.lock``; ``--lock FILE`` holds one more, per run). A run
passes when fly exits 0 (every vehicle holding its pose). A failed run's reason is fly's own
line for each failed vehicle and PX4's words from that vehicle's console log (``Preflight
Fail: ...``, ``Failsafe...``, ``Operation timeout``...), which fly keeps beside its log. It prints
one table row per speed-up (runs passed, wall seconds of each run, load average before → after)
and the reasons, and the fastest speed-up that passed every run.

Needs the PX4 SITL binary (``--bin`` or ``$MISSIONPLAN_PX4_BIN``); without it, it says so and
exits 0 (nothing measured).

    MISSIONPLAN_PX4_BIN=.../px4 python3 bench/bench_px4_speedup.py [--speedups 1,2,5,10,20]
                                     [--runs 3] [--plan plan.json] [--lock FILE]
"""

from __future__ import annotations

import argparse
import fcntl
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PX4_TURN_LOCK = "/tmp/missionplan-px4-sitl.lock"      # the tests' machine-wide PX4 turn
#: PX4's own words worth quoting from an instance's console log
PX4_WORDS = re.compile(r"(Preflight Fail: [^\n]*|Failsafe[^\n]*|Operation timeout[^\n]*|"
                       r"IGN MISSION_ITEM[^\n]*|[Dd]enied[^\n]*|Battery unhealthy[^\n]*)")
FAILED_LINE = re.compile(r"FAILED: (\S+ sysid \d+[^\n]*)|(\S+ sysid \d+): FAILED[^\n]*")


@contextmanager
def flocked(path: str):
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def demo_plan(folder: Path) -> Path:
    from missionplan.demo import bundled_targets_path

    out = folder / "demo-plan"
    argv = [sys.executable, "-m", "missionplan.cli", "plan", "--targets", str(bundled_targets_path()),
            "--out", str(out), "--no-log"]
    r = subprocess.run(argv, capture_output=True, text=True, env=_env())
    if r.returncode != 0:
        raise SystemExit(f"planning the demo plan failed ({r.returncode}): {r.stderr.strip()[-300:]}")
    return out / "plan.json"


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def px4_words(run_dir: Path, sysid: int) -> list[str]:
    """PX4's distinct words from the console log of sysid's instance (instance sysid - 1)."""
    log = run_dir / f"px4-{sysid - 1}" / "sitl.log"
    if not log.is_file():
        return []
    seen: list[str] = []
    for m in PX4_WORDS.finditer(log.read_text(errors="replace")):
        text = re.sub(r"\x1b\[[0-9;]*m", "", m.group(1)).strip()
        if text not in seen:
            seen.append(text)
    return seen[:4]


def one_run(binary: str, plan: Path, speedup: float, work: Path, locks: list[str]) -> dict:
    log_path = work / "fly.mcap"
    fly = [sys.executable, "-m", "missionplan.cli", "fly", str(plan), "--sitl", "px4", "--sitl-bin", binary,
           "--speedup", f"{speedup:g}", "--timeout-s", "150", "--watch-s", "0", "--log", str(log_path)]
    argv = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *fly]
    with ExitStack() as stack:
        for path in locks:
            stack.enter_context(flocked(path))
        load0 = os.getloadavg()[0]
        t0 = time.monotonic()
        r = subprocess.run(argv, capture_output=True, text=True, env=_env(), timeout=900)
        wall_s = time.monotonic() - t0
        load1 = os.getloadavg()[0]
    out = r.stdout + r.stderr
    reasons = []
    for m in FAILED_LINE.finditer(out):
        line = (m.group(1) or m.group(0)).strip()
        sysid = int(re.search(r"sysid (\d+)", line).group(1))
        words = px4_words(log_path.with_suffix(""), sysid)
        reason = line[:160] + (f" [PX4: {'; '.join(words)}]" if words else "")
        if reason not in reasons:
            reasons.append(reason)
    if r.returncode != 0 and not reasons:
        last = out.strip().splitlines()[-1][:200] if out.strip() else "no output"
        reasons.append(f"exit {r.returncode}: {last}")
    return {"ok": r.returncode == 0, "code": r.returncode, "wall_s": wall_s, "load": (load0, load1),
            "reasons": reasons}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default=os.environ.get("MISSIONPLAN_PX4_BIN"), help="PX4 SITL binary")
    ap.add_argument("--speedups", default="1,2,5,10,20")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--plan", type=Path, help="plan.json to fly (default: the demo plan)")
    ap.add_argument("--lock", action="append", default=[], help="one more flock file held per run")
    ap.add_argument("--keep", action="store_true", help="keep the runs' folders (logs, consoles)")
    args = ap.parse_args(argv)
    if not args.bin or not os.access(args.bin, os.X_OK):
        print("no PX4 SITL binary (--bin or MISSIONPLAN_PX4_BIN): nothing measured")
        return 0
    if shutil.which("unshare") is None:
        print("no unshare(1) here: a loopback-only network namespace is needed, nothing measured")
        return 0
    speedups = [float(s) for s in args.speedups.split(",")]
    work = Path(tempfile.mkdtemp(prefix="bench-px4-"))
    plan = args.plan or demo_plan(work)
    locks = [PX4_TURN_LOCK, *args.lock]
    rows = []
    for s in speedups:
        runs = []
        for i in range(args.runs):
            run_dir = work / f"s{s:g}-{i + 1}"
            run_dir.mkdir()
            runs.append(one_run(args.bin, plan, s, run_dir, locks))
            done = runs[-1]
            print(f"speed-up {s:g} run {i + 1}: {'4/4' if done['ok'] else 'FAILED'} in "
                  f"{done['wall_s']:.0f} s" + "".join(f"\n    {x}" for x in done["reasons"]), flush=True)
        rows.append((s, runs))
    print()
    print("| speed-up | passed | wall s of each run | load before → after | what failed |")
    print("|---|---|---|---|---|")
    for s, runs in rows:
        passed = sum(r["ok"] for r in runs)
        walls = ", ".join(f"{r['wall_s']:.0f}" + ("" if r["ok"] else "✗") for r in runs)
        loads = ", ".join(f"{r['load'][0]:.1f} → {r['load'][1]:.1f}" for r in runs)
        why = "; ".join(x for r in runs for x in r["reasons"]) or "—"
        print(f"| {s:g} | {passed} of {len(runs)} | {walls} | {loads} | {why} |")
    good = [s for s, runs in rows if all(r["ok"] for r in runs)]
    print()
    print(f"fastest speed-up that passed {args.runs} of {args.runs}: {max(good):g}" if good
          else f"no speed-up passed {args.runs} of {args.runs}")
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"runs kept in {work}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main())
