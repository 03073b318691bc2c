from fieldnav.devices.gnss.kind import KIND

__all__ = ["KIND"]
