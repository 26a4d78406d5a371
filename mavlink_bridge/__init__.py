"""The arm as a MAVLink component (pymavlink): link, heartbeat, telemetry, commands, params, signing."""
