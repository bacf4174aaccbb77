//! The cache's index: an open-addressing table from 128-bit index keys to value slots.
//!
//! Why not `HashMap`: the evaluation cache of a training run holds 10^5-10^6 keys, far
//! beyond the CPU caches, and a cross block asks for 10^4-10^5 of them at once. A
//! `hashbrown` lookup misses memory twice (control bytes, then the bucket) and cannot be
//! prefetched, so `Cache::fetch` spent most of its time waiting on DRAM (`perf`: 33 % of
//! the coordinator's samples in the probe, 7 % in rehashing). Here a bucket holds the key
//! and its slot together (one miss), probing is linear (the next bucket is usually in the
//! same cache line), and [`SlotTable::prefetch`] lets the caller start the load of a
//! bucket a few lookups ahead, so the misses of a block overlap.
//!
//! Load factor at most 3/4; growth doubles and reinserts (O(len), sequential reads).

use super::cache::KeyHasher;
use std::hash::Hasher;

/// One bucket: the key split in halves (so the bucket is 24 bytes, not a 32-byte
/// `u128`-aligned one) and its slot, `EMPTY` when unused.
#[derive(Clone, Copy)]
struct Bucket {
    lo: u64,
    hi: u64,
    slot: u32,
}

const EMPTY: u32 = u32::MAX;
const VACANT: Bucket = Bucket {
    lo: 0,
    hi: 0,
    slot: EMPTY,
};

/// Keys to slots (`u32`, below `u32::MAX`).
pub(crate) struct SlotTable {
    buckets: Vec<Bucket>,
    mask: usize,
    len: usize,
}

/// Starts loading the cache line of `x` (a hint; no effect on results).
#[inline]
pub(crate) fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: prefetching is a hint on a valid reference; it reads nothing.
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

#[inline]
fn hash(k: u128) -> usize {
    let mut h = KeyHasher::default();
    h.write_u128(k);
    h.finish() as usize
}

impl SlotTable {
    /// An empty table with room for `n` keys before it grows (at least 16 buckets).
    /// O(n): the buckets are allocated and cleared here.
    pub fn with_capacity(n: usize) -> Self {
        let buckets = (n.saturating_mul(4) / 3 + 1).next_power_of_two().max(16);
        SlotTable {
            buckets: vec![VACANT; buckets],
            mask: buckets - 1,
            len: 0,
        }
    }

    /// Keys held.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Starts loading the bucket of `k` into the cache (a hint; no effect on results).
    #[inline]
    pub fn prefetch(&self, k: u128) {
        prefetch(&self.buckets[hash(k) & self.mask]);
    }

    /// The slot of `k`, or `Err(bucket)` naming where [`Self::insert_at`] would put it.
    /// O(1) expected.
    #[inline]
    pub fn find(&self, k: u128) -> Result<u32, usize> {
        let (lo, hi) = (k as u64, (k >> 64) as u64);
        let mut i = hash(k) & self.mask;
        loop {
            let b = &self.buckets[i];
            if b.slot == EMPTY {
                return Err(i);
            }
            if b.lo == lo && b.hi == hi {
                return Ok(b.slot);
            }
            i = (i + 1) & self.mask;
        }
    }

    /// Inserts `k -> slot` into the vacant bucket `at` that [`Self::find`] returned for
    /// `k` (no other insertion in between). Grows the table when it passes 3/4 full.
    #[inline]
    pub fn insert_at(&mut self, at: usize, k: u128, slot: u32) {
        debug_assert!(slot != EMPTY && self.buckets[at].slot == EMPTY);
        self.buckets[at] = Bucket {
            lo: k as u64,
            hi: (k >> 64) as u64,
            slot,
        };
        self.len += 1;
        if 4 * self.len > 3 * self.buckets.len() {
            self.grow();
        }
    }

    fn grow(&mut self) {
        let old = std::mem::replace(&mut self.buckets, vec![VACANT; 2 * (self.mask + 1)]);
        self.mask = self.buckets.len() - 1;
        for b in old.into_iter().filter(|b| b.slot != EMPTY) {
            let k = (b.hi as u128) << 64 | b.lo as u128;
            let mut i = hash(k) & self.mask;
            while self.buckets[i].slot != EMPTY {
                i = (i + 1) & self.mask;
            }
            self.buckets[i] = b;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use std::collections::HashMap;

    #[test]
    fn agrees_with_a_hash_map_through_growth() {
        let mut rng = Rng::new(3);
        let mut t = SlotTable::with_capacity(100);
        let mut reference = HashMap::new();
        // Random wide keys and structured small ones (mixed-radix keys are small numbers).
        for step in 0..20_000u32 {
            let k = if step % 2 == 0 {
                (rng.next_u64() as u128) << 64 | rng.next_u64() as u128
            } else {
                (rng.next_u64() % 5000) as u128
            };
            t.prefetch(k);
            match (t.find(k), reference.get(&k)) {
                (Ok(s), Some(&r)) => assert_eq!(s, r),
                (Err(at), None) => {
                    t.insert_at(at, k, step);
                    reference.insert(k, step);
                }
                (got, want) => panic!("key {k}: table {got:?}, reference {want:?}"),
            }
        }
        assert_eq!(t.len(), reference.len());
        for (&k, &s) in &reference {
            assert_eq!(t.find(k), Ok(s));
        }
        assert!(t.find(u128::MAX).is_err());
    }
}
