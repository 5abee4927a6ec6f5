"""The demo plan as a whole process: ``missionplan plan --targets <demo csv> --out X`` (picture
included) from the shell, beside ``missionplan --help`` and beside the same plan on one thread.

One table, medians of ``--repeats`` runs taken in rounds (every row once per round, so a change
in the machine's load spreads over all rows):

- ``--help``: Python's start-up plus the CLI's (the floor of any command);
- the plan as it runs (the CLI sizes the thread pools itself), and with every pool forced to
  one thread (``OMP_NUM_THREADS=1`` and the like);
- the same two on a busy machine: as many spinning processes as cores run beside it;
- with ``--baseline TREE``: the same rows for another checkout (e.g. main) in the same rounds.

Columns: median wall time, median CPU time (user + sys of the plan and its children), the
ratios to ``--help`` and to one thread (same tree, same load), and the digest of the plan's
outputs -- plan.json without its ``timings_s`` and every mission export -- which must be one
value down the column: threads, load and tree never change the plan.

    python3 bench/bench_plan_process.py [--repeats 7] [--baseline /path/to/other/checkout]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ONE_THREAD = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                               "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")}


def _clean_env(tree: Path, extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ONE_THREAD}
    env["PYTHONPATH"] = str(tree)
    env.update(extra or {})
    return env


def run(tree: Path, argv: list[str], env_extra: dict[str, str] | None, cwd: Path) -> tuple[float, float]:
    """(wall s, CPU s of the child and its children) of one run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "missionplan.cli", *argv], cwd=cwd, check=True,
                   env=_clean_env(tree, env_extra), stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def digest(out: Path) -> str:
    """sha256 over plan.json without its timings and over every mission export."""
    plan = json.loads((out / "plan.json").read_text())
    plan.pop("timings_s", None)
    h = hashlib.sha256(json.dumps(plan, sort_keys=True).encode())
    for f in sorted(out.iterdir()):
        if f.suffix in (".waypoints", ".plan"):
            h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:12]


def _spin() -> None:
    while True:
        pass


class Hog:
    """As many busy processes as cores (the machine someone else is using)."""

    def __enter__(self) -> "Hog":
        ctx = multiprocessing.get_context("spawn")
        self.procs = [ctx.Process(target=_spin, daemon=True) for _ in range(os.cpu_count() or 1)]
        for p in self.procs:
            p.start()
        time.sleep(0.5)
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.join()


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout to measure in the same rounds (e.g. main)")
    ap.add_argument("--no-busy", action="store_true", help="skip the busy-machine rows")
    a = ap.parse_args(argv)
    trees = [("this tree", ROOT)] + ([("baseline", a.baseline.resolve())] if a.baseline else [])
    work = Path(tempfile.mkdtemp(prefix="bench-plan-"))
    try:
        csv = work / "demo.csv"
        subprocess.run([sys.executable, "-m", "missionplan.cli", "demo-targets", "--out", str(csv)],
                       cwd=work, check=True, env=_clean_env(ROOT), stdout=subprocess.DEVNULL)
        cases = []                                # (tree label, row label, tree, argv, env, busy)
        for label, tree in trees:
            cases.append((label, "--help", tree, ["--help"], None, False))
            for busy in ([False] if a.no_busy else [False, True]):
                where = ", busy machine" if busy else ""
                cases.append((label, f"plan{where}", tree, None, None, busy))
                cases.append((label, f"plan, one thread{where}", tree, None, ONE_THREAD, busy))
        walls: dict[int, list[float]] = {i: [] for i in range(len(cases))}
        cpus: dict[int, list[float]] = {i: [] for i in range(len(cases))}
        digests: dict[int, set[str]] = {i: set() for i in range(len(cases))}
        for r in range(a.repeats):
            for busy in (False, True):
                todo = [i for i, c in enumerate(cases) if c[5] == busy]
                if not todo:
                    continue
                order = todo if r % 2 == 0 else todo[::-1]
                hog = Hog() if busy else None
                if hog is not None:
                    hog.__enter__()
                try:
                    for i in order:
                        label, row, tree, argv, env, _ = cases[i]
                        out = work / f"out{i}"
                        shutil.rmtree(out, ignore_errors=True)
                        args = argv or ["plan", "--targets", str(csv), "--out", str(out)]
                        w, c = run(tree, args, env, work)
                        walls[i].append(w)
                        cpus[i].append(c)
                        if argv is None:
                            digests[i].add(digest(out))
                finally:
                    if hog is not None:
                        hog.__exit__(None, None, None)
        med = {i: statistics.median(v) for i, v in walls.items()}
        rows = []
        for i, (label, row, tree, argv, env, busy) in enumerate(cases):
            helpi = next(j for j, c in enumerate(cases) if c[0] == label and c[1] == "--help")
            one = next((j for j, c in enumerate(cases) if c[0] == label and c[5] == busy
                        and c[4] is ONE_THREAD), None)
            rows.append([label, row, f"{med[i]:.2f}", f"{statistics.median(cpus[i]):.2f}",
                         f"{med[i] / med[helpi]:.1f}",
                         f"{med[i] / med[one]:.2f}" if argv is None and one is not None else "",
                         ",".join(sorted(digests[i])) or ""])
        load = os.getloadavg()[0]
        table(f"Demo plan as a whole process (1000 targets, 4 vehicles, picture included), "
              f"{os.cpu_count()} cores, median of {a.repeats} (load average {load:.1f} at the end)",
              ["tree", "run", "wall s", "CPU s", "x --help", "x one thread", "plan digest"], rows)
        all_digests = set().union(*digests.values())
        print(f"plans identical across rows: {'yes' if len(all_digests) == 1 else 'NO ' + str(sorted(all_digests))}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
