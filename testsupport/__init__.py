"""What the tests, the SITL tests and the benchmarks share (not shipped: the wheel holds the
product's packages only): the MAVLink peer, the bridge tests' fake payload app, the end-to-end
harness (the app as a subprocess against the mocked autopilot), the service in the test's own
process (``in_process``), the MAVSDK-based autopilot, the synthetic flight logs, MAVProxy as a
subprocess, and :func:`wait.wait_until`.

Importing it selects MAVLink 2 for pymavlink (``MAVLINK20``, read when ``pymavlink.mavutil``
is first imported), for this process and the apps, demos and tools it starts: the one place
the tests and benchmarks set it (the root ``conftest.py`` imports this package first; the
product's own place is :mod:`mavlink_bridge.link`).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
