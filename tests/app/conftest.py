"""Shared helpers for the app's unit tests: MAVLink 2 pymavlink peers on loopback."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
