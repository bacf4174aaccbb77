//! Content identities: SHA3-256 over canonical bytes.
//!
//! A model is named by the digest of its blob ([`ModelHash`]), a job by the digest of its
//! canonical description ([`JobId`], see [`crate::JobSpec::content_id`]). The digest is
//! cryptographic on purpose: ids travel on a shared network, and a worker recomputes the
//! id of every `JobPut` and `ModelPut` it receives, so a peer cannot put other content
//! under an id a coordinator uses (a 64-bit FNV, the id of protocol version 1, can be
//! collided on purpose in seconds). SHA3-256 is FIPS 202; `sha3` is already in the build
//! through zenoh's own crypto crate, so it costs nothing to compile.
//!
//! Written as 64 lower-case hex digits in key expressions and logs.

use std::fmt;

use sha3::{Digest as _, Sha3_256};

use crate::error::{ProtoError, Result};

/// A SHA3-256 digest, the identity of a model blob or of a job.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Digest(pub [u8; 32]);

/// The content hash of a model blob: [`Digest::of`] its bytes.
pub type ModelHash = Digest;

/// The identity of a job: [`Digest::of`] its canonical description
/// ([`crate::JobSpec::content_id`]).
pub type JobId = Digest;

impl Digest {
    /// The all-zero digest: "no job" in replies that concern none (a malformed request).
    pub const NONE: Digest = Digest([0; 32]);

    /// SHA3-256 of `bytes`. O(len), about 2-3 ns per byte.
    pub fn of(bytes: &[u8]) -> Self {
        Digest(Sha3_256::digest(bytes).into())
    }

    /// SHA3-256 of the concatenation of `parts`, without building it. O(total len).
    pub fn of_parts<'a>(parts: impl IntoIterator<Item = &'a [u8]>) -> Self {
        let mut h = Sha3_256::new();
        for p in parts {
            h.update(p);
        }
        Digest(h.finalize().into())
    }

    /// Parses exactly 64 hex digits (either case). O(1).
    pub fn parse(s: &str) -> Result<Self> {
        if s.len() != 64 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
            let shown: String = s.chars().take(80).collect();
            return Err(ProtoError::InvalidId(format!(
                "digest {shown:?} is not 64 hex digits"
            )));
        }
        let mut out = [0u8; 32];
        for (k, o) in out.iter_mut().enumerate() {
            // Both characters are ASCII hex digits (checked above), so this cannot fail.
            *o = u8::from_str_radix(&s[2 * k..2 * k + 2], 16)
                .map_err(|e| ProtoError::InvalidId(format!("digest: {e}")))?;
        }
        Ok(Digest(out))
    }

    /// The first 12 hex digits, for log lines.
    pub fn short(&self) -> String {
        self.to_string()[..12].to_string()
    }
}

impl fmt::Display for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for b in self.0 {
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl fmt::Debug for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Digest({})", self.short())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha3_256_matches_published_vectors() {
        // FIPS 202 / NIST example values.
        assert_eq!(
            Digest::of(b"").to_string(),
            "a7ffc6f8bf1ed76651c14756a061d662f580ff4de43b49fa82d80a4b80f8434a"
        );
        assert_eq!(
            Digest::of(b"abc").to_string(),
            "3a985da74fe225b2045c172d6bd390bd855f086e3e9d525b46bfe24511431532"
        );
        assert_eq!(Digest::of_parts([&b"a"[..], b"bc"]), Digest::of(b"abc"));
    }

    #[test]
    fn digest_hex_round_trip() {
        let h = Digest::of(b"some model bytes");
        let s = h.to_string();
        assert_eq!(s.len(), 64);
        assert_eq!(Digest::parse(&s).unwrap(), h);
        assert_eq!(Digest::parse(&s.to_uppercase()).unwrap(), h);
        assert!(Digest::parse("123").is_err());
        assert!(Digest::parse(&format!("+{}", &s[1..])).is_err());
        assert!(Digest::parse(&format!("{}g", &s[..63])).is_err());
        assert!(Digest::parse(&format!("{s}0")).is_err());
        assert_eq!(h.short(), s[..12]);
    }
}
