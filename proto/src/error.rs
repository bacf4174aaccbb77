//! The one error type of the crate. Every decoding failure is a value of it, never a panic.

use std::fmt;

/// What went wrong while encoding, decoding or validating a message. Each variant's
/// `Display` is one line that names the problem.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ProtoError {
    /// The first four bytes are not the expected magic (not a ttpi frame at all).
    BadMagic { found: [u8; 4], expected: [u8; 4] },
    /// The peer speaks another protocol (or model blob) version.
    Version { found: u16, expected: u16 },
    /// The input ends before a part that its own header announced.
    Truncated {
        what: &'static str,
        needed: u64,
        available: u64,
    },
    /// A length, count or size exceeds its configured [`crate::Limits`] bound.
    TooLarge {
        what: &'static str,
        size: u64,
        limit: u64,
    },
    /// Bytes that cannot be parsed: unknown tag, bad UTF-8, non-zero padding, trailing bytes...
    Malformed(String),
    /// Parsed, but the parts disagree: shape vs length, hash vs content, unsorted keys, NaN...
    Inconsistent(String),
    /// An id or name that cannot be used in a key expression or as a message field.
    InvalidId(String),
}

impl fmt::Display for ProtoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ProtoError::BadMagic { found, expected } => write!(
                f,
                "bad magic {:?}, expected {:?}",
                String::from_utf8_lossy(found),
                String::from_utf8_lossy(expected)
            ),
            ProtoError::Version { found, expected } => write!(
                f,
                "version mismatch: received version {found}, this build speaks version {expected}"
            ),
            ProtoError::Truncated {
                what,
                needed,
                available,
            } => {
                write!(f, "truncated {what}: needs {needed} bytes, {available} available")
            }
            ProtoError::TooLarge { what, size, limit } => {
                write!(f, "{what} is {size}, over the limit {limit}")
            }
            ProtoError::Malformed(m) => write!(f, "malformed message: {m}"),
            ProtoError::Inconsistent(m) => write!(f, "inconsistent message: {m}"),
            ProtoError::InvalidId(m) => write!(f, "invalid id: {m}"),
        }
    }
}

impl std::error::Error for ProtoError {}

/// Result alias used across the crate.
pub type Result<T> = std::result::Result<T, ProtoError>;

/// Returns `Err(ProtoError::TooLarge)` unless `size <= limit`.
pub(crate) fn check_limit(what: &'static str, size: u64, limit: u64) -> Result<()> {
    if size > limit {
        return Err(ProtoError::TooLarge { what, size, limit });
    }
    Ok(())
}
