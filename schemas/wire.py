"""Encoding images and poses as Foxglove protobuf messages, shared by writer and reader."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from schemas.geometry import Pose


def raw_image(image: npt.NDArray[np.uint8], timestamp_ns: int, frame_id: str) -> RawImage:
    """A ``foxglove.RawImage``: ``mono8`` for (H, W), ``rgb8`` for (H, W, 3)."""
    if image.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {image.dtype}")
    if image.ndim == 2:
        encoding, channels = "mono8", 1
    elif image.ndim == 3 and image.shape[2] == 3:
        encoding, channels = "rgb8", 3
    else:
        raise ValueError(f"unsupported image shape {image.shape}")
    message = RawImage(
        frame_id=frame_id,
        width=int(image.shape[1]),
        height=int(image.shape[0]),
        encoding=encoding,
        step=int(image.shape[1]) * channels,
        data=np.ascontiguousarray(image).tobytes(),
    )
    message.timestamp.FromNanoseconds(timestamp_ns)
    return message


def decode_raw_image(message: RawImage) -> npt.NDArray[np.uint8]:
    """The image back as a numpy array (copy-free view of the message bytes)."""
    channels = {"mono8": 1, "rgb8": 3}.get(message.encoding)
    if channels is None:
        raise ValueError(f"unsupported RawImage encoding {message.encoding!r}")
    flat = np.frombuffer(message.data, dtype=np.uint8)
    rows = flat.reshape(message.height, message.step)[:, : message.width * channels]
    if channels == 1:
        return rows
    return rows.reshape(message.height, message.width, 3)


def pose_in_frame(pose: Pose, timestamp_ns: int, frame_id: str) -> PoseInFrame:
    """A ``foxglove.PoseInFrame`` of a straight-down tool (yaw about z, optical axis -z)."""
    message = PoseInFrame(frame_id=frame_id)
    message.timestamp.FromNanoseconds(timestamp_ns)
    message.pose.position.x = pose.x
    message.pose.position.y = pose.y
    message.pose.position.z = pose.z
    q = message.pose.orientation
    q.x, q.y, q.z, q.w = pose.quaternion_xyzw()
    return message


def decode_pose(message: PoseInFrame) -> Pose:
    q = message.pose.orientation
    yaw = 2.0 * float(np.arctan2(q.y, q.x))
    yaw = float((yaw + np.pi) % (2 * np.pi) - np.pi)
    p = message.pose.position
    return Pose(x=p.x, y=p.y, z=p.z, yaw=yaw)
