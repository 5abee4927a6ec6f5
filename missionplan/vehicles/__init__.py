"""Vehicle operations: missions per autopilot, the MAVLink link, the mission protocol, upload
and flight as step machines on one driver loop."""
