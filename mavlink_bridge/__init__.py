"""The arm as a MAVLink component (pymavlink): link, heartbeat, telemetry, commands, params,
signing. The app talks to it through :mod:`mavlink_bridge.api` and :class:`MavlinkBridge`."""
