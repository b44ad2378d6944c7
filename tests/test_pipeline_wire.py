import numpy as np
import pytest

from pipeline.errors import WireFormatError
from pipeline.packets import catalogue_to_packet, frame_to_packet, packet_to_catalogue, packet_to_frame
from pipeline.wire import MAGIC, Packet, decode_packet, encode_packet
from tests.helpers import make_frames, tiny_catalogue


def test_packet_round_trip_exact_and_aligned():
    a = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    b = np.random.default_rng(0).integers(0, 255, (5, 7, 3), dtype=np.uint8)
    p = Packet("frame", 7, 123456789, "cam", {"x": [1, 2], "s": "é"}, {"a": a, "b": b, "c": np.zeros(0, np.int64)})
    data = encode_packet(p)
    assert data[:4] == MAGIC
    q = decode_packet(data)
    assert (q.kind, q.seq, q.stamp_ns, q.frame_id, q.meta) == ("frame", 7, 123456789, "cam", p.meta)
    for k in p.arrays:
        assert q.arrays[k].dtype == p.arrays[k].dtype
        np.testing.assert_array_equal(q.arrays[k], p.arrays[k])


def test_big_endian_arrays_are_sent_little_endian():
    a = np.arange(5, dtype=">i4")
    q = decode_packet(encode_packet(Packet("frame", 0, arrays={"a": a})))
    np.testing.assert_array_equal(q.arrays["a"], a)


def test_bad_payloads_are_refused():
    data = bytearray(encode_packet(Packet("eos", 3)))
    with pytest.raises(WireFormatError, match="magic"):
        decode_packet(b"XXXX" + bytes(data[4:]))
    data[4] = 9
    with pytest.raises(WireFormatError, match="version 9"):
        decode_packet(bytes(data))
    with pytest.raises(WireFormatError, match="too short"):
        decode_packet(b"C6")
    with pytest.raises(WireFormatError, match="object arrays"):
        encode_packet(Packet("frame", 0, arrays={"o": np.array([object()])}))


def test_frame_and_catalogue_packets():
    f = make_frames(1)[0]
    g = packet_to_frame(decode_packet(encode_packet(frame_to_packet(f))))
    np.testing.assert_array_equal(g.rgb, f.rgb)
    np.testing.assert_array_equal(g.depth, f.depth)
    np.testing.assert_array_equal(g.gt.label, f.gt.label)
    np.testing.assert_allclose(g.gt.objects[1].T_cam_obj, f.gt.objects[1].T_cam_obj)
    cat = tiny_catalogue()
    back = packet_to_catalogue(decode_packet(encode_packet(catalogue_to_packet(cat))))
    assert back.names == cat.names
    np.testing.assert_array_equal(back.by_name("beta").points, cat.by_name("beta").points)
    assert packet_to_catalogue(decode_packet(encode_packet(catalogue_to_packet(None)))) is None


def test_header_is_strict_json_and_floats_round_trip_exactly():
    import json
    rng = np.random.default_rng(3)
    vals = rng.normal(size=50).tolist() + [1e-300, 5e-324, 1.7976931348623157e308, -0.0, 0.1 + 0.2]
    meta = {"f": vals, "np": np.float64(0.25), "i": np.int64(-7), "k": {3: "int key"}, "nan": float("nan")}
    data = encode_packet(Packet("frame", 1, meta=meta))
    hlen = int.from_bytes(data[8:12], "little")
    h = json.loads(data[12:12 + hlen], parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert h["meta"]["f"] == vals                         # every float bit-exact (shortest round-trip form)
    q = decode_packet(data).meta
    assert (q["np"], q["i"], q["k"], q["nan"]) == (0.25, -7, {"3": "int key"}, None)
    assert np.isnan(np.asarray([q["nan"]], float)[0])     # a float array built from it gets NaN back
    with pytest.raises(WireFormatError, match="packet 1: .*object"):
        encode_packet(Packet("frame", 1, meta={"bad": object()}))
