"""ROS 2 peers written from rmw_zenoh's specification, for the tests and ``python -m benchmarks ros2``:
a listener of everything a ROS 2 graph's domain 0 carries and a RealSense-like camera driver node.

Written from rmw_zenoh_cpp's docs/design.md and liveliness_utils.cpp (Jazzy 0.2.x, Kilted 0.6.x,
Rolling) with plain Zenoh, struct, xxhash and mcap-ros2-support's CDR codec, and none of
pipeline.ros2's code: they check it, so they must not share its mistakes. The type hashes were
computed by rosbags 0.11.9 (an independent REP 2011 implementation; the String one is also the
design document's example).
"""
from __future__ import annotations

import json
import socket
import struct
import threading
import time

import numpy as np

__all__ = ["HASH", "SpecListener", "SpecCamera", "free_endpoint"]

HASH = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/CompressedImage": "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "vision_msgs/msg/Detection3DArray": "RIHS01_793f5eab9595ac1c0da07873cc859db42eae51f0ee76056db8562515d830e018",
}


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


_SPEC_TEXTS = {     # the .msg texts (ROS 2 Jazzy), for the peers' own CDR codec
    "sensor_msgs/msg/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
                             "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/msg/CameraInfo": "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
                                  "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
                                  "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
}
_SEP = "=" * 80
_HEADER_DEPS = (f"{_SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
                f"{_SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
_ROI = (f"{_SEP}\nMSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
        "bool do_rectify\n")


def _spec_encoder(ros_type):
    from mcap_ros2._dynamic import serialize_dynamic
    text = _SPEC_TEXTS[ros_type] + _HEADER_DEPS + (_ROI if ros_type.endswith("CameraInfo") else "")
    return serialize_dynamic(ros_type, text)[ros_type]


def _zenoh_session(listen=(), connect=()):
    import zenoh
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return zenoh.open(c)


class SpecListener:
    """Everything under ``@ros2_lv/0/**`` and ``0/**`` that reaches a peer listening on ``endpoint``."""

    def __init__(self):
        self.endpoint = free_endpoint()
        self.session = _zenoh_session(listen=[self.endpoint])
        self.tokens, self.samples, self.lock = [], [], threading.Lock()
        self._subs = [
            self.session.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True),
            self.session.declare_subscriber("0/**", self._on_sample)]

    def _on_token(self, s):
        with self.lock:
            self.tokens.append((str(s.kind).rsplit(".", 1)[-1], str(s.key_expr)))

    def _on_sample(self, s):
        with self.lock:
            self.samples.append((str(s.key_expr), s.payload.to_bytes(),
                                 None if s.attachment is None else s.attachment.to_bytes(), time.time_ns()))

    def close(self):
        for h in self._subs:
            h.undeclare()
        self.session.close()


class SpecCamera:
    """A RealSense-like driver node: colour, aligned depth (16UC1 mm) and camera_info of
    ``frames`` at ``hz``, looped with fresh stamps, with tokens, keys and attachments per the design."""

    COLOR, DEPTH, INFO = "/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info"

    def __init__(self, frames, hz=5.0, extra=None, lockstep=False, own_stamps=False, png_color=False):
        """``lockstep``: the next frame waits for the run's estimates of the last one on
        ``/csa6d/estimates`` (a run with ``--ros2``), so that no frame is dropped. ``own_stamps``:
        the frames go out once, with their own stamps (else looped, with stamps from 1 s on).
        ``png_color``: colour as image_transport's ``.../image_raw/compressed`` (PNG) instead of raw."""
        self.png_color = png_color
        if png_color:
            self.COLOR = self.COLOR + "/compressed"
        self.frames, self.hz, self.lockstep, self.own_stamps = frames, hz, lockstep, own_stamps
        self.posed = threading.Condition()
        self.posed_stamps = set()
        self.endpoint = free_endpoint()
        self.session = _zenoh_session(listen=[self.endpoint])
        zid = str(self.session.info.zid())
        self.tokens = [self.session.liveliness().declare_token(f"@ros2_lv/0/{zid}/0/0/NN/%/%camera/camera")]
        self.pubs = {}
        color_type = "sensor_msgs/msg/CompressedImage" if png_color else "sensor_msgs/msg/Image"
        for i, (topic, typ) in enumerate(((self.COLOR, color_type), (self.DEPTH, "sensor_msgs/msg/Image"),
                                          (self.INFO, "sensor_msgs/msg/CameraInfo")), start=1):
            dds = typ.replace("/msg/", "::msg::dds_::") + "_"
            token = (f"@ros2_lv/0/{zid}/0/{i}/MP/%/%camera/camera/{topic.replace('/', '%')}/{dds}/{HASH[typ]}/"
                     "2::,5:,:,:,,")
            import xxhash
            h = xxhash.xxh3_128_intdigest(token.encode())
            gid = struct.pack("<QQ", h & (2**64 - 1), h >> 64)
            self.tokens.append(self.session.liveliness().declare_token(token))
            self.pubs[topic] = (self.session.declare_publisher(f"0/{topic.strip('/')}/{dds}/{HASH[typ]}"),
                                _spec_encoder(typ), gid)
        if lockstep:
            self.pubs["_estimates"] = self.session.declare_subscriber(
                "0/csa6d/estimates/vision_msgs::msg::dds_::Detection3DArray_/" + HASH["vision_msgs/msg/Detection3DArray"],
                self._on_estimates)
        self.seq = 0
        self.sent = []
        self.stop = threading.Event()
        self.extra = extra
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _on_estimates(self, sample):
        sec, nsec = struct.unpack_from("<iI", sample.payload.to_bytes(), 4)     # header.stamp, after the CDR header
        with self.posed:
            self.posed_stamps.add(sec * 10**9 + nsec)
            self.posed.notify_all()

    def _put(self, topic, msg):
        pub, enc, gid = self.pubs[topic]
        self.seq += 1
        pub.put(enc(msg), attachment=struct.pack("<qqB", self.seq, time.time_ns(), 16) + gid)

    def _run(self):
        stamp = 1_000_000_000
        while not self.stop.is_set():
            for f in self.frames:
                if self.stop.is_set():
                    return
                stamp = f.stamp_ns if self.own_stamps else stamp + int(1e9 / self.hz)
                while not self._send(f, stamp) and not self.stop.is_set():
                    pass              # lockstep: again, with its stamp, until the run takes it
            if self.own_stamps:
                return

    def _send(self, f, stamp) -> bool:
        """Frame ``f`` out with ``stamp``; False when, in lockstep before the run's first
        estimates, it was not posed within a second (sent before the stream started)."""
        hdr = {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9}, "frame_id": "camera_color_optical_frame"}
        h, w = f.rgb.shape[:2]
        mm = np.round(f.depth * 1000).astype("<u2")
        self._put(self.INFO, {"header": hdr, "height": h, "width": w, "distortion_model": "plumb_bob",
                              "d": [0.0] * 5, "k": [float(v) for v in np.asarray(f.K).ravel()],
                              "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                              "p": [float(v) for v in np.hstack([f.K, np.zeros((3, 1))]).ravel()],
                              "binning_x": 0, "binning_y": 0,
                              "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}})
        self._put(self.DEPTH, {"header": hdr, "height": h, "width": w, "encoding": "16UC1", "is_bigendian": 0,
                               "step": w * 2, "data": mm.tobytes()})
        if self.png_color:
            import cv2
            ok, png = cv2.imencode(".png", np.ascontiguousarray(f.rgb[:, :, ::-1]))
            self._put(self.COLOR, {"header": hdr, "format": "rgb8; png compressed bgr8", "data": png.tobytes()})
        else:
            self._put(self.COLOR, {"header": hdr, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0,
                                   "step": w * 3, "data": np.ascontiguousarray(f.rgb).tobytes()})
        if self.extra is not None:
            self.extra(self)
        time.sleep(1.0 / self.hz)
        if self.lockstep:
            with self.posed:
                first = not self.posed_stamps
                ok = self.posed.wait_for(lambda: stamp in self.posed_stamps or self.stop.is_set(),
                                         timeout=1 if first else 20)
            if first and not ok:
                return False
        self.sent.append(stamp)
        return True

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        for t in self.tokens:
            t.undeclare()
        self.session.close()


