"""Every message type of HapticWorld, once: fields, validation, wire form and log form."""

from schemas.base import Header, Message, SchemaError, decode_any
from schemas.messages import (
    IMAGE_FORMATS, JOINT_NAMES, MODES, N_JOINTS, CompressedImage, EpisodeEvent, Heartbeat,
    JointCommand, JointState, OperatorCommand, Prediction, SystemStatus, Tick, TorqueCommand,
)

__all__ = [
    "CompressedImage", "EpisodeEvent", "Header", "Heartbeat", "IMAGE_FORMATS", "JOINT_NAMES",
    "JointCommand", "JointState", "MODES", "Message", "N_JOINTS", "OperatorCommand", "Prediction",
    "SchemaError", "SystemStatus", "Tick", "TorqueCommand", "decode_any",
]
