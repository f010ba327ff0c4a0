"""Plants behind the links: every plant has ``reset(pose=None) -> RobotFrame``,
``step(wheel_refs (3,) [m/s]) -> RobotFrame`` and ``close()`` (as ``omni_env.sim_plant.SimPlant``).

- ``UdpPlant``: a SimTwo-protocol server (our ``omni-nav sim-server``, SimTwo itself, or the gate).
- ``SerialPlant``: the robot (or its emulator) on a serial port, plus the global-vision pose.

Link failures raise ``LinkError`` subclasses (``LinkLost``, ``RobotStalled``, ``TelemetryStale``,
``RobotWatchdog``).
"""

from .errors import LinkError, LinkLost, RobotStalled, RobotWatchdog, TelemetryStale

__all__ = ["LinkError", "LinkLost", "RobotStalled", "RobotWatchdog", "SerialPlant",
           "TelemetryStale", "UdpPlant"]


def __getattr__(name: str):  # lazy: pyserial only when the serial plant is used
    if name == "UdpPlant":
        from .udp_plant import UdpPlant

        return UdpPlant
    if name == "SerialPlant":
        from .serial_plant import SerialPlant

        return SerialPlant
    raise AttributeError(f"module 'omni_env.plants' has no attribute {name!r}")
