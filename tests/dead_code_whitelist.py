"""Names the dead-code check (tests/test_dead_code.py) must not report although no code of
ours calls them: each is called by a library we hand it to. vulture reads this file as if it
were code using the names; it is never imported."""

from arm.servo_bus import SelectPortHandler
from payload_app.mavproxy_payload import PayloadModule

# DynamixelSDK's packet handler calls these on the port handler we give it (our overrides
# replace its busy-polling receive with select()).
CALLED_BY_THE_SDK = (SelectPortHandler.setPacketTimeout, SelectPortHandler.setPacketTimeoutMillis,
                     SelectPortHandler.isPacketTimeout, SelectPortHandler.readPort)

# MAVProxy calls these on a loaded module (mp_module.MPModule's hooks).
CALLED_BY_MAVPROXY = (PayloadModule.idle_task, PayloadModule.mavlink_packet)
