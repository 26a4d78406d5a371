"""The vehicle's attitude and acceleration as the service takes them
(payload_app.vehicle_inputs): no service, no link."""

from __future__ import annotations

from mavlink_bridge.api import AccelerometerSample, AttitudeSample
from payload_app.vehicle_inputs import VehicleInputs


def attitude(t_s: float, boot_ms: int) -> AttitudeSample:
    return AttitudeSample(t_s, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), boot_ms)


def accel(t_s: float, boot_s: float) -> AccelerometerSample:
    return AccelerometerSample(t_s, (0.0, 0.0, -9.81), boot_s, "HIGHRES_IMU")


def test_an_arm_without_mass_ignores_the_acceleration_and_says_nothing() -> None:
    inputs = VehicleInputs(accel_stale_s=0.2, uses_accel=False)
    inputs.on_attitude(attitude(1.0, 500))
    inputs.on_acceleration(accel(1.0, 0.5))
    said: list[str] = []
    inputs.announce_accel(tared=True, accel_reason="stale", say=lambda t, _s: said.append(t))
    assert inputs.latest_attitude() is not None
    assert inputs.accel.accepted == inputs.accel.rejected == 0 and said == []


def test_an_arm_with_mass_takes_the_acceleration_at_its_attitude() -> None:
    inputs = VehicleInputs(accel_stale_s=0.2, uses_accel=True)
    for i in range(3):
        inputs.on_attitude(attitude(1.0 + 0.01 * i, 500 + 10 * i))
    inputs.on_acceleration(accel(1.01, 0.51))
    assert inputs.accel.accepted == 1


def test_the_acceleration_going_stale_and_back_is_said_once_each() -> None:
    inputs = VehicleInputs(accel_stale_s=0.2, uses_accel=True)
    said: list[str] = []

    def say(text: str, _severity: int) -> None:
        said.append(text)

    inputs.announce_accel(tared=False, accel_reason="stale", say=say)  # not tared: nothing
    inputs.announce_accel(tared=True, accel_reason="ok", say=say)  # the normal start
    assert said == []
    inputs.announce_accel(tared=True, accel_reason="no acceleration received", say=say)
    inputs.announce_accel(tared=True, accel_reason="stale", say=say)
    inputs.announce_accel(tared=True, accel_reason="ok", say=say)
    assert said == ["Accel input stale: force sigma widened", "Accel input back"]
