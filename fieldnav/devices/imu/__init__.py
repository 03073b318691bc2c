from fieldnav.devices.imu.kind import KIND

__all__ = ["KIND"]
