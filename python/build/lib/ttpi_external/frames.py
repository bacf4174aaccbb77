"""The ttpi frames an external dynamics process reads and writes.

Layout (all little-endian; see the `proto` crate docs of ttpi for every kind):

    0   4  magic b"TTPI"
    4   2  protocol version (u16, 3)
    6   1  kind (u8)
    7   1  flags (u8, 0)
    8   4  header length H (u32)
    12  H  header fields (fixed-width integers, f64, bool as one byte,
           str as u64 length + UTF-8, opt<T> as u8 0 | u8 1 + T)
    ..     zero padding so that the bulk starts at a multiple of 8
    ..     bulk: raw f64 arrays, row-major

Kinds used here: 8 Error, 12 StepQuery, 13 StepReply, 14 EpisodeQuery,
15 EpisodeReply.
"""

import struct

import numpy as np

MAGIC = b"TTPI"
VERSION = 3
ERROR, STEP_QUERY, STEP_REPLY, EPISODE_QUERY, EPISODE_REPLY = 8, 12, 13, 14, 15
KERNEL_FAILED = 6


class FrameError(ValueError):
    """A frame that cannot be read."""


def _frame(kind, header, bulk=b""):
    out = bytearray(MAGIC + struct.pack("<HBBI", VERSION, kind, 0, len(header)))
    out += header
    out += b"\0" * ((8 - len(out) % 8) % 8)
    out += bulk
    return bytes(out)


def _open(data, want_kind):
    if len(data) < 12 or data[:4] != MAGIC:
        raise FrameError("not a ttpi frame")
    version, kind, flags, hlen = struct.unpack_from("<HBBI", data, 4)
    if version != VERSION:
        raise FrameError(f"protocol version {version}, this package speaks {VERSION}")
    if kind != want_kind or flags != 0:
        raise FrameError(f"frame kind {kind}, expected {want_kind}")
    if 12 + hlen > len(data):
        raise FrameError("truncated header")
    start = 12 + hlen
    start += (8 - start % 8) % 8
    return data[12 : 12 + hlen], start


def _arrays(data, start, shapes):
    out = []
    for rows, cols in shapes:
        n = rows * cols
        if start + 8 * n > len(data):
            raise FrameError("truncated bulk")
        out.append(np.frombuffer(data, dtype="<f8", count=n, offset=start).reshape(rows, cols))
        start += 8 * n
    if start != len(data):
        raise FrameError("trailing bytes after the bulk")
    return out


def decode_step_query(data):
    """(batch, states rows x ds, actions rows x da) of a StepQuery frame."""
    header, start = _open(data, STEP_QUERY)
    if len(header) != 24:
        raise FrameError("bad StepQuery header")
    batch, rows, ds, da = struct.unpack("<QQII", header)
    states, actions = _arrays(data, start, [(rows, ds), (rows, da)])
    return batch, states, actions


def encode_step_reply(batch, next_states, reward):
    """A StepReply frame: next (rows x ds) and reward (rows)."""
    rows, ds = next_states.shape
    header = struct.pack("<QQI", batch, rows, ds)
    bulk = np.ascontiguousarray(next_states, dtype="<f8").tobytes()
    bulk += np.ascontiguousarray(reward, dtype="<f8").tobytes()
    return _frame(STEP_REPLY, header, bulk)


def decode_episode_query(data):
    """(states (steps+1) x ds, actions steps x da) of an EpisodeQuery frame."""
    header, start = _open(data, EPISODE_QUERY)
    if len(header) != 16:
        raise FrameError("bad EpisodeQuery header")
    steps, ds, da = struct.unpack("<QII", header)
    return tuple(_arrays(data, start, [(steps + 1, ds), (steps, da)]))


def encode_episode_reply(success, mu=None):
    """An EpisodeReply frame (mu only for a success)."""
    header = struct.pack("<?", bool(success))
    header += b"\0" if mu is None else b"\1" + struct.pack("<d", float(mu))
    return _frame(EPISODE_REPLY, header)


def encode_error(message, batch=0, code=KERNEL_FAILED):
    """An Error frame: all-zero job id, the batch, the code, one line of message."""
    text = " ".join(str(message).split()).encode("utf-8")[:4000].decode("utf-8", "ignore").encode("utf-8")
    header = b"\0" * 32 + struct.pack("<QHQ", batch, code, len(text)) + text
    return _frame(ERROR, header)
