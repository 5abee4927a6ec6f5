"""missionplan: plan where sensor drones stand and look, emit MAVLink missions, upload, record.

The public API, from here (README "From Python")::

    import missionplan as mp

    result = mp.plan(mp.read_targets("geo.csv"), mp.read_fleet("fleet.toml"))
    mp.write_plan(result, "plans", policy=mp.MissionPolicy(hold_s=30))
    report = mp.fly(result.deployment, "udpout:127.0.0.1:14550", policy=mp.MissionPolicy(hold_s=30))

Importing this package is cheap: the names are re-exported lazily (a module ``__getattr__``), so
``import missionplan`` and ``missionplan --help`` import no numerical, MAVLink or MCAP library;
each name imports its module when it is first used.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# name -> the module it lives in
_API = {
    **dict.fromkeys(("plan", "PlanResult", "summary_lines"), "missionplan.planning.pipeline"),
    **dict.fromkeys(("read_targets",), "missionplan.planning.targets"),
    **dict.fromkeys(("read_fleet", "default_fleet"), "missionplan.planning.fleet"),
    **dict.fromkeys(("read_plan",), "missionplan.planning.planfile"),
    **dict.fromkeys(("bundled_targets_path",), "missionplan.demo"),
    **dict.fromkeys(("GroundStation", "SimulatedFleet", "LinkOptions", "FlightSettings", "UploadReport",
                     "FlightReport", "DownloadResult", "build_missions", "write_plan", "upload", "fly",
                     "fly_simulated", "fly_sitl", "download", "clear"), "missionplan.operations"),
    **dict.fromkeys(("Run", "RunVehicle", "VehicleKey", "MissionPolicy", "parse_connections", "link_labels"),
                    "missionplan.run"),
    **dict.fromkeys(("WatchOptions", "ReplanInputs", "WatchReport"), "missionplan.watching"),
    **dict.fromkeys(("WatchSettings",), "missionplan.vehicles.watch"),
    **dict.fromkeys(("read_log",), "missionplan.log.reader"),
    **dict.fromkeys(("Recorder",), "missionplan.log.writer"),
}

__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'missionplan' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
