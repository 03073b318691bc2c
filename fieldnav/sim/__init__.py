"""The simulated world: terrain, Jackal physics and physical sensor models (no bytes here)."""

from fieldnav.sim.physics import JackalModel, JackalParams, JackalState, MotorCurrents
from fieldnav.sim.sensors import (
    Datum,
    GnssErrorModel,
    GnssFix,
    GnssParams,
    ImuModel,
    ImuParams,
    ImuSample,
    LidarModel,
    LidarParams,
    lidar_scan,
)
from fieldnav.sim.world import World, parse_world, world_from_mapping

__all__ = [
    "Datum", "GnssErrorModel", "GnssFix", "GnssParams", "ImuModel", "ImuParams", "ImuSample",
    "JackalModel", "JackalParams", "JackalState", "LidarModel", "LidarParams", "MotorCurrents",
    "World", "lidar_scan", "parse_world", "world_from_mapping",
]
