"""The lidar device kind: see kind.py (its DeviceKind) and fieldnav.devices.registry."""
