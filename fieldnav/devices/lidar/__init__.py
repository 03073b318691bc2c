from fieldnav.devices.lidar.kind import KIND

__all__ = ["KIND"]
