"""The simulation: everything that stands in for the hardware and the vehicle, for the demo, the
bench rig and the tests. The service (:mod:`payload_app.runtime`) never imports it.

- :mod:`payload_app.sim.world`: the arm plant, the perch bar and the vehicle behind emulated
  servos and IMU (:class:`~payload_app.sim.world.SimWorld`);
- :mod:`payload_app.sim.rig`: the emulated hardware served to an app in another process;
- :mod:`payload_app.sim.mock_autopilot`, :mod:`payload_app.sim.mock_px4`: the mocked
  ArduPilot and PX4, on :mod:`payload_app.sim.links` (raw sockets), flying
  :mod:`payload_app.sim.vehicle_motion`; the mocked ArduPilot's routing, mission and vehicle
  messages are :mod:`~payload_app.sim.autopilot_routing`,
  :mod:`~payload_app.sim.autopilot_mission` and :mod:`~payload_app.sim.autopilot_messages`.

Importing this package registers the world of ``servos.driver = "emulated"`` with
:func:`payload_app.assembly.register_world`: the service builds it from the config's driver,
as it opens the real servo bus for ``"dynamixel"``.
"""

from payload_app.assembly import register_world
from payload_app.sim.world import emulated_world

register_world("emulated", emulated_world)
