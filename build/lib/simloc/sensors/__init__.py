"""Sensor models, looked up by name: `get_sensor("kinect_v1", noise_scale=2.0)`.

A new model is one new module here with a class decorated `@SENSORS.register("name")`,
imported below.
"""

from simloc.sensors import blur as _blur  # noqa: F401  (registers "blur11")
from simloc.sensors import external as _external  # noqa: F401  (registers "external")
from simloc.sensors import ideal as _ideal  # noqa: F401  (registers "ideal")
from simloc.sensors import kinect_v1 as _kinect_v1  # noqa: F401  (registers "kinect_v1")
from simloc.sensors import stereo as _stereo  # noqa: F401  (registers "stereo")
from simloc.sensors.base import SENSORS, FrameContext, SensorModel, get_sensor, sensor_names

__all__ = ["SENSORS", "FrameContext", "SensorModel", "get_sensor", "sensor_names"]
