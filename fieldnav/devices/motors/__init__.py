from fieldnav.devices.motors.kind import KIND

__all__ = ["KIND"]
