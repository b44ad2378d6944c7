"""ROS 2 message definitions (the .msg texts with their dependencies) and dict builders.

mcap-ros2-support encodes and decodes messages from these texts; nothing of ROS is needed.
A definition is the type's own text followed, per dependency, by a line of 80 '=',
``MSG: pkg/Type`` and that type's text.
"""
from __future__ import annotations

import numpy as np

from geometry.transforms import make_T, matrix_to_quat_wxyz, quat_wxyz_to_matrix

__all__ = ["MSGDEFS", "IMAGE", "COMPRESSED_IMAGE", "CAMERA_INFO", "DETECTION3D_ARRAY", "POSE_STAMPED",
           "TF_MESSAGE", "header", "stamp_to_ns", "pose_dict", "pose_to_T", "image_msg",
           "camera_info_msg", "detection3d_array_msg"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DETECTION3D_ARRAY = "vision_msgs/msg/Detection3DArray"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

_SEP = "=" * 80

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_POINT = "float64 x\nfloat64 y\nfloat64 z\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "Point position\nQuaternion orientation\n"
_POSE_WITH_COV = "Pose pose\nfloat64[36] covariance\n"
_TRANSFORM = "Vector3 translation\nQuaternion rotation\n"
_TRANSFORM_STAMPED = "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
_OBJECT_HYPOTHESIS = "string class_id\nfloat64 score\n"
_OBJECT_HYPOTHESIS_WITH_POSE = "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
_BBOX3D = "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n"
_DETECTION3D = ("std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox3D bbox\n"
                "string id\n")
_DETECTION3D_ARRAY = "std_msgs/Header header\nDetection3D[] detections\n"
_REGION_OF_INTEREST = "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"


def _def(text: str, deps: list[tuple[str, str]]) -> str:
    parts = [text]
    for name, body in deps:
        parts.append(f"{_SEP}\nMSG: {name}\n{body}")
    return "\n".join(parts)


_HDR_DEPS = [("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME)]

MSGDEFS: dict[str, str] = {
    IMAGE: _def("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                "uint32 step\nuint8[] data\n", _HDR_DEPS),
    COMPRESSED_IMAGE: _def("std_msgs/Header header\nstring format\nuint8[] data\n", _HDR_DEPS),
    CAMERA_INFO: _def("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
                      "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
                      "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
                      _HDR_DEPS + [("sensor_msgs/RegionOfInterest", _REGION_OF_INTEREST)]),
    POSE_STAMPED: _def("std_msgs/Header header\nPose pose\n",
                       _HDR_DEPS + [("geometry_msgs/Pose", _POSE), ("geometry_msgs/Point", _POINT),
                                    ("geometry_msgs/Quaternion", _QUATERNION)]),
    TF_MESSAGE: _def("geometry_msgs/TransformStamped[] transforms\n",
                     [("geometry_msgs/TransformStamped", _TRANSFORM_STAMPED)] + _HDR_DEPS +
                     [("geometry_msgs/Transform", _TRANSFORM), ("geometry_msgs/Vector3", _VECTOR3),
                      ("geometry_msgs/Quaternion", _QUATERNION)]),
    DETECTION3D_ARRAY: _def(_DETECTION3D_ARRAY,
                            _HDR_DEPS + [("vision_msgs/Detection3D", _DETECTION3D),
                                         ("vision_msgs/ObjectHypothesisWithPose", _OBJECT_HYPOTHESIS_WITH_POSE),
                                         ("vision_msgs/ObjectHypothesis", _OBJECT_HYPOTHESIS),
                                         ("geometry_msgs/PoseWithCovariance", _POSE_WITH_COV),
                                         ("geometry_msgs/Pose", _POSE), ("geometry_msgs/Point", _POINT),
                                         ("geometry_msgs/Quaternion", _QUATERNION),
                                         ("vision_msgs/BoundingBox3D", _BBOX3D),
                                         ("geometry_msgs/Vector3", _VECTOR3)]),
}


# --- builders (plain dicts as mcap-ros2-support encodes them) ----------------------------------

def header(stamp_ns: int, frame_id: str) -> dict:
    return {"stamp": {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)},
            "frame_id": frame_id}


def stamp_to_ns(stamp) -> int:
    """A decoded builtin_interfaces/Time (object or dict) -> integer nanoseconds."""
    if isinstance(stamp, dict):
        return int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"])
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose_dict(T: np.ndarray) -> dict:
    """4x4 transform -> geometry_msgs/Pose dict (metres; quaternion stored x, y, z, w)."""
    w, x, y, z = matrix_to_quat_wxyz(T[:3, :3])
    return {"position": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
            "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}}


def pose_to_T(pose) -> np.ndarray:
    """A decoded geometry_msgs/Pose -> 4x4 transform."""
    p, o = pose.position, pose.orientation
    return make_T(quat_wxyz_to_matrix([o.w, o.x, o.y, o.z]), [p.x, p.y, p.z])


def image_msg(array: np.ndarray, encoding: str, stamp_ns: int, frame_id: str) -> dict:
    """numpy image -> sensor_msgs/Image dict. ``encoding`` names the layout of ``array``."""
    a = np.ascontiguousarray(array)
    h, w = a.shape[:2]
    return {"header": header(stamp_ns, frame_id), "height": h, "width": w, "encoding": encoding,
            "is_bigendian": 0, "step": int(a.strides[0]), "data": a.tobytes()}


def camera_info_msg(K: np.ndarray, width: int, height: int, stamp_ns: int, frame_id: str,
                    distortion: np.ndarray | None = None) -> dict:
    K = np.asarray(K, float)
    P = np.zeros((3, 4))
    P[:, :3] = K
    return {"header": header(stamp_ns, frame_id), "height": height, "width": width,
            "distortion_model": "plumb_bob",
            "d": [float(v) for v in (distortion if distortion is not None else np.zeros(5))],
            "k": [float(v) for v in K.ravel()], "r": [float(v) for v in np.eye(3).ravel()],
            "p": [float(v) for v in P.ravel()], "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def detection3d_array_msg(stamp_ns: int, frame_id: str, detections: list[dict]) -> dict:
    """``detections``: dicts with keys name, T (4x4), score, id, and optional covariance (6x6,
    ROS order x, y, z, rot x, rot y, rot z) and size (3,) metres."""
    out = []
    for d in detections:
        cov = d.get("covariance")
        cov = [0.0] * 36 if cov is None else [float(v) for v in np.asarray(cov, float).ravel()]
        size = d.get("size")
        size = (0.0, 0.0, 0.0) if size is None else size
        pose = pose_dict(d["T"])
        out.append({
            "header": header(stamp_ns, frame_id),
            "results": [{"hypothesis": {"class_id": d["name"], "score": float(d.get("score", 1.0))},
                         "pose": {"pose": pose, "covariance": cov}}],
            "bbox": {"center": pose, "size": {"x": float(size[0]), "y": float(size[1]), "z": float(size[2])}},
            "id": str(d.get("id", "")),
        })
    return {"header": header(stamp_ns, frame_id), "detections": out}
