"""The frames against the byte layout of ttpi's proto crate (its docs and tests)."""

import struct
import unittest

import numpy as np

from ttpi_external import frames


class Frames(unittest.TestCase):
    def test_step_query_bytes_of_the_proto_docs(self):
        # proto's test `step_query_layout_byte_by_byte`: batch 5, 2 rows, 1 state, 1 action.
        data = bytes([0x54, 0x54, 0x50, 0x49, 3, 0, 12, 0, 24, 0, 0, 0])
        data += struct.pack("<QQII", 5, 2, 1, 1) + b"\0" * 4
        data += np.array([0.0, 1.0, 10.0, 11.0], "<f8").tobytes()
        batch, s, a = frames.decode_step_query(data)
        self.assertEqual(batch, 5)
        np.testing.assert_array_equal(s, [[0.0], [1.0]])
        np.testing.assert_array_equal(a, [[10.0], [11.0]])

    def test_step_reply_layout(self):
        b = frames.encode_step_reply(7, np.array([[1.0, 2.0]]), np.array([-0.5]))
        self.assertEqual(b[:12], bytes([0x54, 0x54, 0x50, 0x49, 3, 0, 13, 0, 20, 0, 0, 0]))
        self.assertEqual(struct.unpack_from("<QQI", b, 12), (7, 1, 2))
        self.assertEqual(len(b), 32 + 24)
        np.testing.assert_array_equal(np.frombuffer(b, "<f8", offset=32), [1.0, 2.0, -0.5])

    def test_error_is_one_line_and_bounded(self):
        b = frames.encode_error("bad\nthing " + "x" * 5000, batch=3)
        hlen = struct.unpack_from("<I", b, 8)[0]
        batch, code, n = struct.unpack_from("<QHQ", b, 12 + 32)
        text = b[12 + 32 + 18 : 12 + 32 + 18 + n].decode()
        self.assertEqual((batch, code), (3, 6))
        self.assertEqual(hlen, 32 + 18 + n)
        self.assertTrue(text.startswith("bad thing ") and n <= 4000 and "\n" not in text)

    def test_bad_frames_are_refused(self):
        with self.assertRaises(frames.FrameError):
            frames.decode_step_query(b"XXXX" + bytes(40))
        good = frames._frame(12, struct.pack("<QQII", 0, 2, 1, 1), bytes(32))
        with self.assertRaises(frames.FrameError):
            frames.decode_step_query(good[:-8])


if __name__ == "__main__":
    unittest.main()
