import struct

import cv2
import numpy as np
import pytest

from recordings import decode as D
from recordings.errors import UnsupportedEncodingError


def img(a, enc, step=None):
    a = np.ascontiguousarray(a)
    return {"height": a.shape[0], "width": a.shape[1], "encoding": enc, "is_bigendian": 0,
            "step": step or a.strides[0], "data": a.tobytes()}


@pytest.fixture
def rgb():
    return np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)


def test_colour_encodings(rgb):
    np.testing.assert_array_equal(D.decode_color(img(rgb, "rgb8")), rgb)
    np.testing.assert_array_equal(D.decode_color(img(rgb[..., ::-1], "bgr8")), rgb)
    rgba = np.concatenate([rgb, np.full((5, 7, 1), 255, np.uint8)], axis=2)
    np.testing.assert_array_equal(D.decode_color(img(rgba, "rgba8")), rgb)
    bgra = np.concatenate([rgb[..., ::-1], np.full((5, 7, 1), 9, np.uint8)], axis=2)
    np.testing.assert_array_equal(D.decode_color(img(bgra, "bgra8")), rgb)
    g = rgb[..., 0].copy()
    out = D.decode_color(img(g, "mono8"))
    assert out.shape == (5, 7, 3) and np.array_equal(out[..., 2], g)


def test_row_padding_is_respected(rgb):
    padded = np.zeros((5, 7 * 3 + 3), np.uint8)
    padded[:, :21] = rgb.reshape(5, 21)
    m = {"height": 5, "width": 7, "encoding": "rgb8", "step": 24, "data": padded.tobytes()}
    np.testing.assert_array_equal(D.decode_color(m), rgb)


def test_depth_encodings():
    mm = np.array([[0, 1000], [1500, 65535]], np.uint16)
    np.testing.assert_allclose(D.decode_depth(img(mm, "16UC1")), mm / 1000.0, rtol=1e-6)
    m = np.array([[0.5, np.nan], [2.25, 0]], np.float32)
    out = D.decode_depth(img(m, "32FC1"))
    assert out[0, 1] == 0 and out[1, 0] == np.float32(2.25)
    big = img(mm.byteswap(), "16UC1")
    big["is_bigendian"] = 1
    np.testing.assert_allclose(D.decode_depth(big), mm / 1000.0, rtol=1e-6)


def test_unknown_encoding_is_named():
    with pytest.raises(UnsupportedEncodingError, match="yuv422"):
        D.decode_color(img(np.zeros((2, 2, 2), np.uint8), "yuv422"))
    with pytest.raises(UnsupportedEncodingError, match="rgb8"):
        D.decode_depth(img(np.zeros((2, 2, 3), np.uint8), "rgb8"))


def test_short_data_is_refused(rgb):
    m = img(rgb, "rgb8")
    m["data"] = m["data"][:10]
    with pytest.raises(UnsupportedEncodingError, match="10 bytes"):
        D.decode_color(m)


def test_compressed_colour_png_jpeg(rgb):
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(D.decode_compressed_color({"format": "rgb8; png compressed bgr8", "data": buf.tobytes()}), rgb)
    with pytest.raises(UnsupportedEncodingError):
        D.decode_compressed_color({"format": "jpeg", "data": b"not an image"})


def test_ros_compressed_depth_16u_and_32f():
    mm = np.array([[0, 1000], [1234, 4000]], np.uint16)
    _, png = cv2.imencode(".png", mm)
    m = {"format": "16UC1; compressedDepth png", "data": struct.pack("<iff", 0, 0, 0) + png.tobytes()}
    np.testing.assert_allclose(D.decode_compressed_depth(m), mm / 1000.0, rtol=1e-6)
    # 32FC1: inverse depth quantisation  value = qa / depth + qb
    depth = np.array([[0.0, 1.0], [2.0, 4.0]])
    qa, qb = 1000.0, 10.0
    inv = np.where(depth > 0, qa / np.maximum(depth, 1e-9) + qb, 0).astype(np.uint16)
    _, png = cv2.imencode(".png", inv)
    m = {"format": "32FC1; compressedDepth png", "data": struct.pack("<iff", 0, qa, qb) + png.tobytes()}
    np.testing.assert_allclose(D.decode_compressed_depth(m), depth, atol=1e-3)


def test_camera_matrix_ros_and_foxglove():
    k = [500.0, 0.0, 320.0, 0.0, 510.0, 240.0, 0.0, 0.0, 1.0]
    K, w, h = D.camera_matrix({"k": k, "width": 4, "height": 3})
    assert K.shape == (3, 3) and (w, h) == (4, 3) and K[1, 1] == 510.0 and K[0, 2] == 320.0
    K2, _, _ = D.camera_matrix({"K": k, "width": 4, "height": 3})
    np.testing.assert_array_equal(K, K2)


@pytest.mark.parametrize("k", [[0.0] * 9, [500.0, 0, 320, 0, float("nan"), 240, 0, 0, 1],
                               [500.0, 0, 320, 0, 0.0, 240, 0, 0, 1], [float("inf"), 0, 320, 0, 500, 240, 0, 0, 1]])
def test_camera_matrix_refuses_intrinsics_that_are_zero_or_not_finite(k):
    from recordings.errors import BadMessageError
    with pytest.raises(BadMessageError, match=r"zero or not finite .*fx = k\[0\] > 0"):
        D.camera_matrix({"k": k, "width": 640, "height": 480}, "f.mcap: topic /camera/color/camera_info")
