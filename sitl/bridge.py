"""Launch real ArduPilot or PX4 SITL instances for a deployment, or attach to running ones.

ArduPilot (``arducopter``, measured with ArduCopter 4.7): instance ``i`` of sysid ``N`` is
started as

    arducopter --model + --speedup S --instance i --sysid N \
               --home LAT,LON,ALT_M,0 --defaults COPTER_PARM,OURS_PARM

in its own working directory ``<run dir>/ardupilot-<i>`` (it writes ``eeprom.bin``, its
dataflash logs under ``logs/`` and our ``sitl.log`` of its console there). ``COPTER_PARM`` is
the copter default parameter file of the ArduPilot tree the binary was built in (when found);
``OURS_PARM`` is written per instance: the simulated servo mount (below) and any parameters
the caller adds (e.g. ``SIM_GPS1_ENABLE 0`` for an instance that never gets a GPS fix).
Defaults files are applied before the vehicle initialises, so the mount is active at boot
without the reboot a parameter change at run time would need. The sysid comes from
``--sysid`` (the parameter is MAV_SYSID since 4.7, SYSID_THISMAV before; the option works on
both). Its first serial port listens on TCP ``5760 + 10 i``; connect with
``tcp:127.0.0.1:5760+10i``. SITL binds every address: run it in a loopback-only network
namespace where other programs could be disturbed (tests do, see ``tests/conformance``).

Gimbal: as ArduPilot's own autotest sets up a servo mount — ``MNT1_TYPE 1`` (servo),
``MNT1_PITCH_MIN -90`` / ``MNT1_PITCH_MAX 20`` degrees, ``MNT1_DEFLT_MODE 1`` (neutral: level
until commanded), ``SERVO9_FUNCTION 6`` (pan), ``SERVO10_FUNCTION 7`` (tilt),
``SERVO11_FUNCTION 8`` (roll); servos 1-4 are the motors. The mount then reports
GIMBAL_DEVICE_ATTITUDE_STATUS and follows DO_GIMBAL_MANAGER_PITCHYAW (measured: -50 deg
commanded, -50.1 deg reported 3 s later). ``gimbal=False`` leaves the mount out.

PX4 (``px4``, measured with PX4 v1.16.0 SIH): instance ``i`` is started as ``px4 -i i -d ETC``
with ``PX4_SYS_AUTOSTART=10040`` (SIH quadrotor, no external simulator), ``PX4_HOME_LAT/LON/ALT``
and ``PX4_SIM_SPEED_FACTOR``; its offboard MAVLink stream goes to UDP ``14540 + i`` on
loopback and its sysid is ``i + 1`` (its start-up script sets ``MAV_SYS_ID`` from the
instance). missionplan listens with ``udpin:127.0.0.1:14540+i``. Parameters go in as
``PX4_PARAM_<NAME>=<value>`` environment variables, which PX4's start-up script sets before the
airframe's defaults (so they win over them). Each instance gets one MAVLink link, not PX4's
five: a ``px4-rc.mavlink`` of ours in its working directory, first on PATH (PX4's ``rcS`` sources
``px4-rc.mavlink`` from PATH, its hook for user-defined streams), starts a ``custom`` link to
14540+i with ``PX4_STREAMS_HZ`` (PX4's own links send ~400 messages a second of its clock, 20
times that a wall second at speed-up 20: more than a ground station on a shared core parses in
time to answer PX4's mission requests). PX4 runs without real-time scheduling
(``_no_realtime``). PX4 SIH runs in lock-step: *at most* at its speed factor, slower when the
CPU is short (measured: 4 instances on 2 busy cores reach 4-5 times real time). PX4 keeps a
lock and a socket per instance number in ``/tmp`` (``/tmp/px4_lock-<i>``): two runs of the same
instance number on one machine, even in different network namespaces, collide; the bridge
refuses to start an instance number another PX4 holds.

Gimbal on PX4: ``MNT_MODE_IN 4`` (MAVLink gimbal protocol v2, which starts PX4's gimbal
manager), ``MNT_MODE_OUT 0`` (AUX: the manager drives outputs itself; SIH simulates no
gimbal) and ``MNT_RANGE_PITCH 180`` (the output is clamped to +-range/2: PX4's default 90 stops
a -50 deg pitch at -45, measured). PX4 then reports GIMBAL_DEVICE_ATTITUDE_STATUS with the attitude it outputs, and
follows a mission's DO_GIMBAL_MANAGER_PITCHYAW once the mission has given the autopilot
primary control (DO_GIMBAL_MANAGER_CONFIGURE -2/-2, which PX4 missions built by
``missionplan.vehicles.mission`` carry): the manager starts with no one in control and refuses
the navigator's PITCHYAW otherwise (``src/modules/gimbal/input_mavlink.cpp``).

Instances are stopped by their PIDs (SIGTERM, then SIGKILL after a grace period), and always
on exit, even when launching fails half way. Readiness (EKF / GPS) is not waited for here;
the flight code waits for it (about 45 s of vehicle time on ArduCopter, i.e. ~45/S s wall).
Errors are :class:`sitl.errors.SitlError` (one line; ``exit_code`` 2 for a missing or
unusable binary, 4 for an instance that failed).
"""

from __future__ import annotations

import ctypes
import fcntl
import math
import os
import resource
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

from .errors import SitlError

#: ``fly --sitl KIND``'s speed-up when none is given. PX4: the fastest measured that flew the
#: demo plan (4 vehicles, 2 cores) 3 times out of 3 (bench/bench_px4_speedup.py: 1, 2, 5, 10 and
#: 20 all did once ``PX4_SITL_PARAMS`` kept PX4's HRT queue from stalling; docs/REFERENCE.md).
DEFAULT_SPEEDUP: dict[str, float] = {"ardupilot": 20.0, "px4": 20.0}

_PR_CAPBSET_DROP, _CAP_SYS_NICE = 24, 23       # linux/prctl.h, linux/capability.h
ARDUPILOT_BASE_PORT = 5760
PX4_BASE_PORT = 14540
PX4_LOCK_PREFIX = "/tmp/px4_lock"              # PX4's per-instance lock (platforms/posix main.cpp)
PX4_SIH_AUTOSTART = "10040"

#: The simulated servo mount of the SITL runs (see the module doc).
ARDUPILOT_MOUNT_PARAMS: dict[str, float] = {
    "MNT1_TYPE": 1, "MNT1_PITCH_MIN": -90, "MNT1_PITCH_MAX": 20, "MNT1_DEFLT_MODE": 1,
    "SERVO9_FUNCTION": 6, "SERVO10_FUNCTION": 7, "SERVO11_FUNCTION": 8,
}
#: A parameter that keeps an ArduCopter 4.7 SITL from ever getting a GPS fix, so it never
#: becomes ready to arm ("SIM_GPS_DISABLE" of older versions does not exist in 4.7).
ARDUPILOT_NO_GPS_PARAMS: dict[str, float] = {"SIM_GPS1_ENABLE": 0}
#: What PX4 streams on the one link we open, in Hz of *its* clock (the only MAVLink link of an
#: instance; see the module doc): what a ground station reads. Heartbeat, STATUSTEXT, command
#: acks, the mission protocol and events come on every PX4 link anyway.
PX4_STREAMS_HZ: dict[str, float] = {
    "GLOBAL_POSITION_INT": 2.0, "ATTITUDE": 2.0, "GIMBAL_DEVICE_ATTITUDE_STATUS": 1.0,
    "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "GPS_RAW_INT": 1.0, "HOME_POSITION": 0.5,
}
#: The start-up script's ``px4-rc.mavlink`` for our instances, found first on PATH (the hook
#: PX4's ``rcS`` leaves for "user defined mavlink streams"): one link, mode custom.
PX4_RC_MAVLINK = "\n".join([
    "#!/bin/sh",
    "# written by missionplan's sitl/bridge.py: PX4's MAVLink for a SIH instance reached on",
    "# UDP 14540+i, one link carrying what a ground station reads (instead of PX4's five links",
    "# and their hundreds of messages a second of its clock)",
    "udp_offboard_port_local=$((14580+px4_instance))",
    "udp_offboard_port_remote=$((14540+px4_instance))",
    "mavlink start -x -u $udp_offboard_port_local -r 4000000 -f -m custom -o $udp_offboard_port_remote",
    *(f"mavlink stream -u $udp_offboard_port_local -s {name} -r {hz:g}"
      for name, hz in PX4_STREAMS_HZ.items()),
    "",
])

#: PX4's gimbal manager on MAVLink gimbal protocol v2 input, AUX output (see the module doc).
PX4_MOUNT_PARAMS: dict[str, float] = {"MNT_MODE_IN": 4, "MNT_MODE_OUT": 0, "MNT_RANGE_PITCH": 180}
#: Every PX4 instance: no in-flight gyro calibration module (``IMU_GYRO_CAL_EN 0``; SIH's gyros
#: are calibrated by its airframe). On arming that module re-schedules its own periodic HRT call
#: from its work queue while PX4's HRT thread is inside the same call's callout; PX4's POSIX
#: ``hrt_call_invoke`` then enters the call in its callout queue a second time, the queue loops,
#: and every interval-scheduled work item stops for good: SIH's simulated baro, magnetometer, GPS
#: and battery ("Preflight Fail: No valid data from Baro 0", "... from Compass 0", "Battery
#: unhealthy", then "Failsafe: blind land"). Measured with PX4 v1.16.0 on 2 loaded cores: about
#: one run of the 4-vehicle demo plan in two at speed-ups 2-20; ``work_queue status`` then shows
#: every item with an interval at 0 Hz, the callback-driven ones at full rate
#: (``platforms/posix/src/px4/common/drv_hrt.cpp``, ``src/modules/gyro_calibration``).
PX4_SITL_PARAMS: dict[str, float] = {"IMU_GYRO_CAL_EN": 0}
#: PX4 SIH's simulated GPS with fewer than 4 satellites reports no fix (sensor_gps_sim), so the
#: vehicle never gets a position and never becomes ready.
PX4_NO_GPS_PARAMS: dict[str, float] = {"SIM_GPS_USED": 0}


def _no_realtime() -> None:
    """In the child, before PX4 starts: no real-time scheduling for it. Run as root, PX4 SITL
    gives its simulator and estimator threads SCHED_FIFO 99 and its MAVLink threads 50; a few
    instances sped up then take both cores from everything else (measured: MAVLink silent for
    seconds, the ground station and the machine's other users starved). Without the right it
    falls back to normal threads (``px4_task_spawn_cmd`` on EPERM; work queues inherit)."""
    try:
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    except (ValueError, OSError):
        pass
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_CAPBSET_DROP, _CAP_SYS_NICE, 0, 0, 0)   # root: no CAP_SYS_NICE after exec
    except (OSError, AttributeError):
        pass


def _usage_error(text: str) -> SitlError:
    err = SitlError(text)
    err.exit_code = 2
    return err


@dataclass
class SitlInstance:
    kind: str
    instance: int
    sysid: int
    argv: list[str]
    workdir: Path
    connection_string: str
    env: dict[str, str] = field(default_factory=dict)
    process: subprocess.Popen | None = None
    failed: str | None = None                # why, when the caller marks it failed

    @property
    def log_path(self) -> Path:
        return self.workdir / "sitl.log"

    def start(self) -> "SitlInstance":
        self.workdir.mkdir(parents=True, exist_ok=True)
        log = open(self.workdir / "sitl.log", "wb")
        try:
            self.process = subprocess.Popen(self.argv, cwd=self.workdir, stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, env={**os.environ, **self.env},
                                            start_new_session=True,
                                            preexec_fn=_no_realtime if self.kind == "px4" else None)
        except OSError as exc:
            raise SitlError(f"cannot start {self.argv[0]}: {exc.strerror or exc}") from exc
        finally:
            log.close()
        return self

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process else None

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def exited_on_its_own(self) -> bool:
        """True once the process ended without us stopping it."""
        return self.process is not None and self.process.poll() is not None

    def stop(self, grace_s: float = 5.0) -> None:
        p = self.process
        if p is None or p.poll() is not None:
            return
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=grace_s)


def find_binary(kind: str, binary: str | None = None) -> str:
    """The SITL binary: the given path, else $MISSIONPLAN_<KIND>_BIN, else on PATH."""
    if kind not in ("ardupilot", "px4"):
        raise _usage_error(f"unknown SITL kind {kind!r} (ardupilot or px4)")
    name = {"ardupilot": "arducopter", "px4": "px4"}[kind]
    candidate = binary or os.environ.get(f"MISSIONPLAN_{kind.upper()}_BIN") or shutil.which(name)
    if not candidate:
        raise _usage_error(f"no {kind} SITL binary: give --sitl-bin PATH, set "
                           f"MISSIONPLAN_{kind.upper()}_BIN or put {name} on PATH")
    path = Path(candidate).expanduser()
    if not path.is_file() or not os.access(path, os.X_OK):
        raise _usage_error(f"{path}: not an executable file")
    return str(path)


def _ardupilot_defaults(binary: str) -> list[str]:
    """copter.parm of the ArduPilot tree the binary lives in (build/sitl/bin/arducopter)."""
    p = Path(binary).resolve()
    for root in list(p.parents)[:5]:
        parm = root / "Tools" / "autotest" / "default_params" / "copter.parm"
        if parm.is_file():
            return [str(parm)]
    return []


def _check_number(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _usage_error(f"SITL: {name} must be a finite number, got {value!r}")
    return float(value)


def _parm_text(params: Mapping[str, float]) -> str:
    lines = []
    for name, value in params.items():
        if not name or not all(c.isalnum() or c == "_" for c in name):
            raise _usage_error(f"SITL parameter {name!r}: not a parameter name")
        v = _check_number(f"parameter {name}", value)
        lines.append(f"{name} {int(v) if v == int(v) else repr(v)}")
    return "\n".join(lines) + "\n"


def px4_param_env(params: Mapping[str, float]) -> dict[str, str]:
    """``PX4_PARAM_<NAME>`` environment variables for PX4's start-up script (``rcS``)."""
    out = {}
    for line in _parm_text(params).splitlines() if params else ():
        name, value = line.split()
        out[f"PX4_PARAM_{name}"] = value
    return out


def plan_instances(kind: str, binary: str, sysids: list[int], *, home_lat_deg: float,
                   home_lon_deg: float, home_alt_m: float = 0.0, root: Path,
                   speedup: float = 1.0, gimbal: bool = True,
                   params: Mapping[str, float] | None = None,
                   instance_params: Mapping[int, Mapping[str, float]] | None = None,
                   homes: Mapping[int, tuple[float, float]] | None = None
                   ) -> list[SitlInstance]:
    """The instances to launch, one per sysid (not started); writes each instance's parm file.
    ``homes[sysid]``: that instance's own home (lat, lon; its launch pad), else the common one.

    ``params`` go to every instance, ``instance_params[sysid]`` to one (after the mount
    parameters, so they can override them): an ArduPilot parm file, PX4 ``PX4_PARAM_*``
    environment variables.
    """
    speedup = _check_number("speedup", speedup)
    if speedup <= 0:
        raise _usage_error(f"SITL: speedup must be positive, got {speedup:g}")
    for name, v in (("home latitude", home_lat_deg), ("home longitude", home_lon_deg),
                    ("home altitude", home_alt_m)):
        _check_number(name, v)
    if len(set(sysids)) != len(sysids):
        raise _usage_error(f"SITL: sysids must be distinct, got {sysids}")
    for sysid in sysids:
        if not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise _usage_error(f"SITL: sysid must be an integer in 1..255, got {sysid!r}")
    extra = instance_params or {}
    unknown = sorted(set(extra) - set(sysids))
    if unknown:
        raise _usage_error(f"SITL: parameters given for sysid(s) {unknown} not in the fleet")
    out = []
    common = (home_lat_deg, home_lon_deg)
    for i, sysid in enumerate(sysids):
        home_lat_deg, home_lon_deg = (homes or {}).get(sysid, common)
        _check_number("home latitude", home_lat_deg)
        _check_number("home longitude", home_lon_deg)
        wd = Path(root) / f"{kind}-{i}"
        if kind == "ardupilot":
            wd.mkdir(parents=True, exist_ok=True)
            ours = wd / "missionplan.parm"
            merged = dict(ARDUPILOT_MOUNT_PARAMS) if gimbal else {}
            merged.update(params or {})
            merged.update(extra.get(sysid, {}))
            ours.write_text(_parm_text(merged) if merged else "\n")
            defaults = ",".join(_ardupilot_defaults(binary) + [str(ours)])
            argv = [binary, "--model", "+", "--speedup", f"{speedup:g}", "--instance", str(i),
                    "--sysid", str(sysid),
                    "--home", f"{home_lat_deg:.7f},{home_lon_deg:.7f},{home_alt_m:.2f},0",
                    "--defaults", defaults]
            conn = f"tcp:127.0.0.1:{ARDUPILOT_BASE_PORT + 10 * i}"
            out.append(SitlInstance(kind, i, sysid, argv, wd, conn))
        elif kind == "px4":
            if sysid != i + 1:
                raise _usage_error(f"PX4 SITL instance {i} has sysid {i + 1}, the plan wants "
                                   f"{sysid}: number the fleet's sysids 1..N for PX4 SITL")
            etc = Path(binary).resolve().parent.parent / "etc"
            argv = [binary, "-i", str(i), "-d", str(etc)] if etc.is_dir() else [binary, "-i", str(i), "-d"]
            env = {"PX4_SYS_AUTOSTART": PX4_SIH_AUTOSTART, "PX4_HOME_LAT": f"{home_lat_deg:.7f}",
                   "PX4_HOME_LON": f"{home_lon_deg:.7f}", "PX4_HOME_ALT": f"{home_alt_m:.1f}",
                   "PX4_SIMULATOR": "sihsim", "HEADLESS": "1",
                   "PX4_SIM_SPEED_FACTOR": f"{speedup:g}"}
            merged = dict(PX4_SITL_PARAMS)
            merged.update(PX4_MOUNT_PARAMS if gimbal else {})
            merged.update(params or {})
            merged.update(extra.get(sysid, {}))
            env.update(px4_param_env(merged))
            wd.mkdir(parents=True, exist_ok=True)
            (wd / "px4-rc.mavlink").write_text(PX4_RC_MAVLINK)
            env["PATH"] = f"{wd}{os.pathsep}{os.environ.get('PATH', os.defpath)}"
            conn = f"udpin:127.0.0.1:{PX4_BASE_PORT + i}"
            out.append(SitlInstance(kind, i, sysid, argv, wd, conn, env=env))
        else:
            raise _usage_error(f"unknown SITL kind {kind!r} (ardupilot or px4)")
    return out


class SitlFleet:
    """Started instances. ``stop()`` ends them all; the working directories of instances that
    failed (exited on their own, or marked with :meth:`mark_failed`) are kept and reported,
    the others removed (and the run folder too when the fleet made it and it is empty)."""

    def __init__(self, instances: list[SitlInstance], root: Path, owns_root: bool,
                 progress: Callable[[str], None] | None = None, made_root: bool = False):
        self.instances = instances
        self.root = root
        self._owns_root = owns_root
        self._made_root = made_root             # a given run folder that did not exist before
        self._progress = progress
        self.kept_logs: dict[int, Path] = {}

    def connection_strings(self) -> dict[int, str]:
        return {s.sysid: s.connection_string for s in self.instances}

    def instance(self, sysid: int) -> SitlInstance:
        for s in self.instances:
            if s.sysid == sysid:
                return s
        raise KeyError(sysid)

    def log_dir(self, sysid: int) -> Path:
        """The working directory (console log ``sitl.log``, dataflash ``logs/``) of a sysid."""
        return self.instance(sysid).workdir

    def mark_failed(self, sysid: int, reason: str = "failed") -> Path:
        """Keep this instance's logs at stop; returns where they are."""
        s = self.instance(sysid)
        s.failed = reason
        return s.workdir

    def stop(self) -> dict[int, Path]:
        """Stop every instance; returns {sysid: kept log directory} of the failed ones."""
        for s in self.instances:
            if s.failed is None and s.exited_on_its_own():
                s.failed = f"exited with code {s.process.returncode}"
            s.stop()
        for s in self.instances:
            if s.failed is not None:
                if s.sysid not in self.kept_logs:
                    self.kept_logs[s.sysid] = s.workdir
                    if self._progress:
                        self._progress(f"{s.kind} SITL instance {s.instance} (sysid {s.sysid}) "
                                       f"{s.failed}: its logs are kept in {s.workdir}")
            else:
                shutil.rmtree(s.workdir, ignore_errors=True)
        if self._owns_root and not self.kept_logs:
            shutil.rmtree(self.root, ignore_errors=True)
        elif self._made_root:
            _remove_if_empty(self.root)
        return dict(self.kept_logs)

    def __enter__(self) -> "SitlFleet":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _check_px4_instance_free(instance: int, workdir: Path) -> None:
    """PX4 refuses to start an instance number whose lock another PX4 holds ("PX4 server already
    running"), in any network namespace of the machine: say so before starting."""
    path = f"{PX4_LOCK_PREFIX}-{instance}"
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return                                   # no lock file: free
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
    except OSError:
        raise SitlError(f"px4 SITL instance {instance}: another PX4 on this machine holds {path} "
                        f"(instance numbers are machine-wide): stop it first") from None
    finally:
        os.close(fd)


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()                          # only when nothing is left in it
    except OSError:
        pass


def start_fleet(kind: str, sysids: list[int], *, binary: str | None = None, home_lat_deg: float,
                home_lon_deg: float, home_alt_m: float = 0.0, root: str | Path | None = None,
                settle_s: float = 1.0, speedup: float = 1.0, gimbal: bool = True,
                params: Mapping[str, float] | None = None,
                instance_params: Mapping[int, Mapping[str, float]] | None = None,
                progress: Callable[[str], None] | None = None,
                homes: Mapping[int, tuple[float, float]] | None = None) -> SitlFleet:
    """Plan and start the instances (see :func:`plan_instances`); checks none died within
    ``settle_s`` wall seconds. Raises SitlError (stopping every instance started so far)."""
    exe = find_binary(kind, binary)
    owns = root is None
    base = Path(tempfile.mkdtemp(prefix=f"missionplan-{kind}-")) if owns else Path(root)
    made = not owns and not os.path.lexists(base)
    try:
        instances = plan_instances(kind, exe, sysids, home_lat_deg=home_lat_deg,
                                   home_lon_deg=home_lon_deg, home_alt_m=home_alt_m, root=base,
                                   speedup=speedup, gimbal=gimbal, params=params,
                                   instance_params=instance_params, homes=homes)
    except BaseException:
        if owns:
            shutil.rmtree(base, ignore_errors=True)
        elif made:
            for wd in sorted(base.glob(f"{kind}-*")):
                shutil.rmtree(wd, ignore_errors=True)
            _remove_if_empty(base)
        raise
    fleet = SitlFleet(instances, base, owns, progress, made_root=made)
    try:
        for s in instances:
            if kind == "px4":
                _check_px4_instance_free(s.instance, s.workdir)
            s.start()
            if progress:
                progress(f"started {kind} SITL instance {s.instance} (sysid {s.sysid}, pid {s.pid}, "
                         f"speed-up {speedup:g}) on {s.connection_string}")
        time.sleep(settle_s)
        dead = [s for s in instances if not s.alive()]
        if dead:
            s = dead[0]
            tail = s.log_path.read_text(errors="replace").strip().splitlines()[-1:] or [""]
            said = f": {tail[0][:200]}" if tail[0] else " (it printed nothing)"
            raise SitlError(f"{kind} SITL instance {s.instance} exited with code "
                            f"{s.process.returncode}{said} (logs in {s.workdir})")
    except BaseException:
        fleet.stop()
        raise
    return fleet


def launch_sitl(deployment, *, kind: str, binary: str | None = None, speedup: float | None = None,
                run_dir: str | Path | None = None, home_alt_m: float | None = None,
                gimbal: bool = True, params: Mapping[str, float] | None = None,
                instance_params: Mapping[int, Mapping[str, float]] | None = None,
                settle_s: float = 1.0, progress: Callable[[str], None] | None = print
                ) -> tuple[list[SitlFleet], dict[int, str]]:
    """Start one SITL instance per pose of ``deployment`` for ``missionplan fly --sitl``.

    Arguments:
        deployment: a ``missionplan.types.Deployment``; each pose's ``sysid`` becomes an
            instance's ``--sysid``, home is its launch pad (the transit's ``pad_lat_deg``,
            ``pad_lon_deg``; without a transit the deployment's ``home_lat_deg``,
            ``home_lon_deg``) at ``home_alt_m`` (default ``deployment.origin.alt_m``, metres AMSL).
        kind: ``"ardupilot"`` or ``"px4"``.
        binary: the SITL executable (else ``$MISSIONPLAN_<KIND>_BIN``, else on PATH).
        speedup: SITL's ``--speedup`` / PX4's speed factor (None: ``DEFAULT_SPEEDUP`` of the
            kind). ArduCopter is armable ~45 s of vehicle time after boot: ~4.5 s wall at 10 on
            an idle core. PX4 SIH runs in lock-step, *at most* that fast.
        run_dir: the run's folder; instance ``i`` works in ``run_dir/<kind>-<i>``. None: a
            temporary folder, removed at stop unless an instance failed.
        gimbal: configure the simulated servo mount (ArduPilot) or PX4's gimbal manager (see
            the module doc).
        params / instance_params: extra parameters for every instance / by sysid (e.g.
            ``{3: ARDUPILOT_NO_GPS_PARAMS}`` or ``{3: PX4_NO_GPS_PARAMS}`` for a vehicle that
            never becomes ready).
        settle_s: wall seconds to wait before checking that no instance died at start.
        progress: called with one line per started instance and per kept log folder.

    Returns ``([fleet], {sysid: connection string})``. ``fleet.stop()`` ends every instance
    (always call it, e.g. in ``finally``); ``fleet.mark_failed(sysid, reason)`` before it keeps
    that instance's logs, whose folder it reports through ``progress`` and returns
    ({sysid: path}); an instance that exited on its own is kept the same way.

    Raises :class:`sitl.errors.SitlError`: ``exit_code`` 2 for a missing binary or a bad
    argument, 4 for an instance that failed to start (its log folder named in the message).
    """
    binary = find_binary(kind, binary)
    if speedup is None:
        speedup = DEFAULT_SPEEDUP.get(kind, 1.0)
    alt = float(deployment.origin.alt_m) if home_alt_m is None else home_alt_m
    transit = getattr(deployment, "transit", None)
    homes = {}
    for p in deployment.poses:
        legs = transit.for_vehicle(p.name) if transit is not None else None
        if legs is not None:
            homes[p.sysid] = (legs.pad_lat_deg, legs.pad_lon_deg)
    fleet = start_fleet(kind, [p.sysid for p in deployment.poses], binary=binary,
                        home_lat_deg=deployment.home_lat_deg,
                        home_lon_deg=deployment.home_lon_deg, home_alt_m=alt,
                        root=Path(run_dir).resolve() if run_dir is not None else None,
                        settle_s=settle_s, speedup=speedup, gimbal=gimbal, params=params,
                        instance_params=instance_params, progress=progress, homes=homes)
    return [fleet], fleet.connection_strings()
