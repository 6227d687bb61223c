"""The robot as it is sensed: wheel encoders, a gyro and a delayed pose, their settings and their streams."""

from .config import Encoders, Gyro, PoseSensor, Sensors, realistic
from .readings import AppliedTorques, EncoderReading, GyroReading, PoseReading, Reading
from .streams import SensorStreams, stream_arrays

__all__ = ["Encoders", "Gyro", "PoseSensor", "Sensors", "realistic", "SensorStreams", "stream_arrays", "EncoderReading",
           "GyroReading", "PoseReading", "AppliedTorques", "Reading"]
