#!/usr/bin/env python3
"""A stand-in for an ArduCopter SITL binary, for checking ``sitl_tests/test_ardupilot_sitl.py``
itself on a machine without ArduPilot: the project's mocked autopilot on SITL's ports (GCS on
TCP 5760 + 10·I, companion on 5762 + 10·I, SERIAL2 on 5763 + 10·I). It takes (and ignores)
SITL's other options.

    ARDUPILOT_SITL_BIN=sitl_tests/reliability/fake_sitl.py pytest sitl_tests/test_ardupilot_sitl.py

Passing against the stand-in shows the tests' own logic works; only a real SITL run shows
the app works with ArduPilot.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from payload_app.sim.mock_autopilot import MockAutopilot


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--instance", "-I", type=int, default=0)
    _args, _rest = ap.parse_known_args()
    base = 5760 + 10 * _args.instance
    mock = MockAutopilot(companion=f"tcpin:127.0.0.1:{base + 2}",
                         gcs=(f"tcpin:127.0.0.1:{base}", f"tcpin:127.0.0.1:{base + 3}"),
                         nav_leg_s=1.0,
                         # SITL keeps its key in eeprom.bin, in the folder it runs in
                         signing_storage=Path("signing-key.bin"))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    mock.start()
    try:
        stop.wait()
    finally:
        mock.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
