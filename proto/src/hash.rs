//! Content hashes of models: 64-bit FNV-1a over a model blob's canonical bytes.
//!
//! FNV-1a 64: `h = 0xcbf29ce484222325`; for each byte `b`: `h ^= b; h = h * 0x100000001b3`
//! (wrapping, mod 2^64). Not cryptographic: it names versions of models that the
//! coordinator itself produced, so only accidental collisions matter (about n^2 / 2^65
//! for n models, negligible for the handful a run keeps).

use std::fmt;

use crate::error::{ProtoError, Result};

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// FNV-1a 64 of `bytes`. O(len), one multiply per byte.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h = FNV_OFFSET;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(FNV_PRIME);
    }
    h
}

/// The content hash of a model blob; written as 16 lower-case hex digits in key expressions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ModelHash(pub u64);

impl ModelHash {
    /// Hash of a blob's bytes. O(len).
    pub fn of(blob: &[u8]) -> Self {
        ModelHash(fnv1a64(blob))
    }

    /// Parses exactly 16 hex digits (either case). O(1).
    pub fn parse(s: &str) -> Result<Self> {
        if s.len() != 16 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(ProtoError::InvalidId(format!(
                "model hash {s:?} is not 16 hex digits"
            )));
        }
        u64::from_str_radix(s, 16)
            .map(ModelHash)
            .map_err(|e| ProtoError::InvalidId(format!("model hash {s:?}: {e}")))
    }
}

impl fmt::Display for ModelHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a64_matches_published_vectors() {
        // Reference values of the FNV specification (draft-eastlake-fnv).
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }

    #[test]
    fn hash_hex_round_trip() {
        let h = ModelHash::of(b"some model bytes");
        let s = h.to_string();
        assert_eq!(s.len(), 16);
        assert_eq!(ModelHash::parse(&s).unwrap(), h);
        assert_eq!(ModelHash::parse(&s.to_uppercase()).unwrap(), h);
        assert!(ModelHash::parse("123").is_err());
        assert!(ModelHash::parse("+123456789abcdef").is_err());
        assert!(ModelHash::parse("0123456789abcdeg").is_err());
    }
}
