//! The low-level byte work shared by frames and model blobs: the 12-byte prefix, bincode
//! headers, zero padding to 8, raw little-endian f64 arrays, and a bounds-checked cursor.

use bincode::config::{self, Configuration, Fixint, LittleEndian, NoLimit};
use bincode::error::DecodeError;
use bincode::{Decode, Encode};

use crate::error::{check_limit, ProtoError, Result};
use crate::limits::{Limits, HEADER_HARD_LIMIT};
use crate::message::{Array2, NodeArray};

/// Bytes before a header: magic (4), version (2), kind (1), flags (1), header length (4).
pub(crate) const PREFIX_LEN: usize = 12;

type EncodeConfig = Configuration<LittleEndian, Fixint, NoLimit>;

/// Fixed-width little-endian integers: every field has one size, easy to read elsewhere.
const ENCODE: EncodeConfig = config::standard().with_little_endian().with_fixed_int_encoding();

/// A valid header never makes bincode claim more than this many times its length: a
/// container claims `count * size_of::<T>()` up front, at most 3x the bytes its items
/// take on the wire (48-byte `(String, String)` for 16 bytes of empty strings), plus the
/// bytes read.
const CLAIM_FACTOR: usize = 4;

/// Decodes `bytes` with bincode's claim limit set to the smallest power of 4 (from 1 KiB)
/// that is at least `CLAIM_FACTOR * bytes.len()`. Bincode checks a container's claimed
/// size against the limit before reserving it, so a lying length makes it allocate at
/// most about `16 * len` bytes (1 KiB for a small header), whatever it declares.
fn decode_bounded<H: Decode<()>>(bytes: &[u8]) -> std::result::Result<(H, usize), DecodeError> {
    fn with<H: Decode<()>, const L: usize>(b: &[u8]) -> std::result::Result<(H, usize), DecodeError> {
        let c = config::standard()
            .with_little_endian()
            .with_fixed_int_encoding()
            .with_limit::<L>();
        bincode::decode_from_slice(b, c)
    }
    let claim = bytes.len().saturating_mul(CLAIM_FACTOR);
    if claim <= 0x400 {
        with::<H, 0x400>(bytes)
    } else if claim <= 0x1000 {
        with::<H, 0x1000>(bytes)
    } else if claim <= 0x4000 {
        with::<H, 0x4000>(bytes)
    } else if claim <= 0x1_0000 {
        with::<H, 0x1_0000>(bytes)
    } else if claim <= 0x4_0000 {
        with::<H, 0x4_0000>(bytes)
    } else if claim <= 0x10_0000 {
        with::<H, 0x10_0000>(bytes)
    } else {
        with::<H, { CLAIM_FACTOR * HEADER_HARD_LIMIT }>(bytes)
    }
}

/// The prefix fields of a frame or a blob.
pub(crate) struct Prefix {
    pub kind: u8,
}

/// Starts a frame or blob: prefix, bincode header, zero padding to a multiple of 8, and
/// room for `bulk_len` more bytes. Errors when the header or the total exceed `limits`.
pub(crate) fn start<H: Encode>(
    magic: [u8; 4],
    version: u16,
    kind: u8,
    header: &H,
    bulk_len: usize,
    limits: &Limits,
) -> Result<Vec<u8>> {
    let h = bincode::encode_to_vec(header, ENCODE)
        .map_err(|e| ProtoError::Malformed(format!("cannot encode header: {e}")))?;
    check_limit("header length", h.len() as u64, limits.header_bound() as u64)?;
    let body = PREFIX_LEN + h.len();
    let total = (body + pad_len(body))
        .checked_add(bulk_len)
        .ok_or(ProtoError::TooLarge {
            what: "payload",
            size: u64::MAX,
            limit: limits.max_payload as u64,
        })?;
    check_limit("payload", total as u64, limits.max_payload as u64)?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&magic);
    out.extend_from_slice(&version.to_le_bytes());
    out.push(kind);
    out.push(0);
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&h);
    out.resize(body + pad_len(body), 0);
    Ok(out)
}

/// Zero bytes that bring `len` to a multiple of 8.
pub(crate) fn pad_len(len: usize) -> usize {
    (8 - len % 8) % 8
}

/// Appends `xs` as little-endian f64. O(len).
pub(crate) fn put_f64s(out: &mut Vec<u8>, xs: &[f64]) {
    // Resize once, then fill fixed-size chunks: the loop compiles to a plain copy on
    // little-endian machines (pushing 8 bytes at a time was 3x slower).
    let at = out.len();
    out.resize(at + 8 * xs.len(), 0);
    for (c, x) in out[at..].chunks_exact_mut(8).zip(xs) {
        c.copy_from_slice(&x.to_le_bytes());
    }
}

/// The bit width of each column of `xs` (`cols` per row): the fewest bits that hold
/// its largest index, at least 1. O(len).
pub(crate) fn bit_widths(xs: &[u16], cols: usize) -> Vec<u8> {
    let mut max = vec![0u16; cols];
    for row in xs.chunks_exact(cols) {
        for (m, &x) in max.iter_mut().zip(row) {
            *m = (*m).max(x);
        }
    }
    max.iter()
        .map(|&m| (16 - m.leading_zeros()).max(1) as u8)
        .collect()
}

/// Bytes [`put_packed`] writes for `rows` rows of `widths`: the bits rounded up to
/// whole bytes, then to a multiple of 8. `None` on overflow.
pub(crate) fn packed_len(rows: u64, widths: &[u8]) -> Option<u64> {
    let row_bits: u64 = widths.iter().map(|&w| u64::from(w)).sum();
    let bytes = rows.checked_mul(row_bits)?.div_ceil(8);
    bytes.checked_add((8 - bytes % 8) % 8)
}

/// Appends `xs` (`widths.len()` columns per row, each index below `2^width`) as one
/// bit stream, row-major, column 0 of a row first, each index least significant bit
/// first, then zero bytes to a multiple of 8. O(len).
pub(crate) fn put_packed(out: &mut Vec<u8>, xs: &[u16], widths: &[u8]) {
    let start = out.len();
    let rows = xs.len() / widths.len().max(1);
    if let Some(len) = packed_len(rows as u64, widths) {
        out.reserve(len as usize);
    }
    // Whole 32-bit words leave the accumulator at once (it holds < 32 + 16 bits), so the
    // stream is the same as byte by byte, with a quarter of the appends (the coordinator's
    // hot loop for every advantage batch).
    let (mut acc, mut bits) = (0u64, 0u32);
    for row in xs.chunks_exact(widths.len()) {
        for (&x, &w) in row.iter().zip(widths) {
            acc |= u64::from(x) << bits;
            bits += u32::from(w);
            if bits >= 32 {
                out.extend_from_slice(&(acc as u32).to_le_bytes());
                acc >>= 32;
                bits -= 32;
            }
        }
    }
    while bits > 0 {
        out.push(acc as u8);
        acc >>= 8;
        bits = bits.saturating_sub(8);
    }
    let n = out.len() - start;
    out.resize(out.len() + pad_len(n), 0);
}

/// A cursor over received bytes; every read checks the remaining length first.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Reader { buf, pos: 0 }
    }

    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// The next `n` bytes, or `Truncated` if fewer remain.
    pub(crate) fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8]> {
        if n > self.remaining() {
            return Err(ProtoError::Truncated {
                what,
                needed: n as u64,
                available: self.remaining() as u64,
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }

    /// Reads and checks magic, version and flags; returns the kind byte.
    pub(crate) fn prefix(&mut self, magic: [u8; 4], version: u16) -> Result<Prefix> {
        let found = self.array::<4>("magic")?;
        if found != magic {
            return Err(ProtoError::BadMagic {
                found,
                expected: magic,
            });
        }
        let v = u16::from_le_bytes(self.array::<2>("version")?);
        if v != version {
            return Err(ProtoError::Version {
                found: v,
                expected: version,
            });
        }
        let [kind, flags] = self.array::<2>("kind and flags")?;
        if flags != 0 {
            return Err(ProtoError::Malformed(format!(
                "flags byte is {flags}, expected 0"
            )));
        }
        Ok(Prefix { kind })
    }

    /// Reads the header length, the bincode header (which must fill it exactly) and the
    /// zero padding after it.
    pub(crate) fn header<H: Decode<()>>(&mut self, limits: &Limits) -> Result<H> {
        let len = u32::from_le_bytes(self.array::<4>("header length")?) as usize;
        check_limit("header length", len as u64, limits.header_bound() as u64)?;
        let bytes = self.take(len, "header")?;
        let (h, used) = decode_bounded(bytes).map_err(|e| header_error(e, len))?;
        if used != len {
            return Err(ProtoError::Malformed(format!(
                "header of {len} bytes holds {} trailing bytes",
                len - used
            )));
        }
        let pad = self.take(pad_len(self.pos), "padding")?;
        if pad.iter().any(|&b| b != 0) {
            return Err(ProtoError::Malformed("non-zero padding after the header".into()));
        }
        Ok(h)
    }

    /// A `(rows, cols)` array of little-endian f64, after checking the shape against
    /// `limits` and the byte count against what remains (before allocating).
    pub(crate) fn f64_array(
        &mut self,
        what: &'static str,
        rows: u64,
        cols: u64,
        limits: &Limits,
    ) -> Result<Array2> {
        check_limit(what, rows, limits.max_points as u64)?;
        check_limit(what, cols, limits.max_dim as u64)?;
        let n = self.f64_count(what, rows.checked_mul(cols))?;
        let data = self.f64s(what, n)?;
        Array2::new(rows as usize, cols as usize, data)
    }

    /// `rows` rows of bit-packed node indices of the given column `widths` (each 1 to
    /// 16; see [`put_packed`]) and the zero padding to 8, after checking the shape against
    /// `limits` and the byte count against what remains (before allocating).
    pub(crate) fn packed_array(
        &mut self,
        what: &'static str,
        rows: u64,
        widths: &[u8],
        limits: &Limits,
    ) -> Result<NodeArray> {
        check_limit(what, rows, limits.max_points as u64)?;
        check_limit(what, widths.len() as u64, limits.max_dim as u64)?;
        if let Some(w) = widths.iter().find(|&&w| !(1..=16).contains(&w)) {
            return Err(ProtoError::Malformed(format!(
                "{what}: a column of {w} bits (1 to 16)"
            )));
        }
        // As many indices as f64 values the payload could hold, so that decoding never
        // allocates more than twice the payload limit's worth (a 1-bit column packs 8
        // indices in a byte, each a u16 in memory).
        let count = rows.saturating_mul(widths.len() as u64);
        check_limit(what, count, limits.max_payload as u64 / 8)?;
        let Some(bytes) = packed_len(rows, widths).filter(|&b| b <= self.remaining() as u64) else {
            return Err(ProtoError::Truncated {
                what,
                needed: packed_len(rows, widths).unwrap_or(u64::MAX),
                available: self.remaining() as u64,
            });
        };
        let raw = self.take(bytes as usize, what)?;
        let cols = widths.len();
        let mut data = Vec::with_capacity(rows as usize * cols);
        let (mut acc, mut bits, mut next) = (0u64, 0u32, 0usize);
        for _ in 0..rows {
            for &w in widths {
                while bits < u32::from(w) {
                    acc |= u64::from(raw[next]) << bits;
                    next += 1;
                    bits += 8;
                }
                data.push((acc & ((1u64 << w) - 1)) as u16);
                acc >>= w;
                bits -= u32::from(w);
            }
        }
        // What follows the last index: zero bits, then zero bytes.
        if acc != 0 || raw[next..].iter().any(|&b| b != 0) {
            return Err(ProtoError::Malformed(format!(
                "non-zero padding after the {what}"
            )));
        }
        NodeArray::new(rows as usize, cols, data)
    }

    /// Checks that `count` f64 fit in the remaining bytes; returns it as usize.
    pub(crate) fn f64_count(&self, what: &'static str, count: Option<u64>) -> Result<usize> {
        let bytes = count.and_then(|c| c.checked_mul(8));
        match bytes {
            Some(b) if b <= self.remaining() as u64 => Ok((b / 8) as usize),
            _ => Err(ProtoError::Truncated {
                what,
                needed: bytes.unwrap_or(u64::MAX),
                available: self.remaining() as u64,
            }),
        }
    }

    /// `n` little-endian f64; the caller checked `n` with [`Reader::f64_count`].
    pub(crate) fn f64s(&mut self, what: &'static str, n: usize) -> Result<Vec<f64>> {
        let bytes = self.take(n * 8, what)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("chunks of 8")))
            .collect())
    }

    /// Errors unless every byte was consumed.
    pub(crate) fn finish(&self) -> Result<()> {
        if self.remaining() != 0 {
            return Err(ProtoError::Malformed(format!(
                "{} trailing bytes",
                self.remaining()
            )));
        }
        Ok(())
    }
}

fn header_error(e: DecodeError, len: usize) -> ProtoError {
    match e {
        DecodeError::LimitExceeded => ProtoError::Malformed(format!(
            "a length in the {len}-byte header claims more than the header can hold"
        )),
        DecodeError::UnexpectedEnd { .. } => {
            ProtoError::Malformed("header ends before its last field (a length says more)".into())
        }
        e => ProtoError::Malformed(format!("header: {e}")),
    }
}
