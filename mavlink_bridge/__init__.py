"""The arm as a MAVLink component on pymavlink.

Link, heartbeat, telemetry, commands, parameters and signing.
"""
