//! The evaluation cache: every multi-index is sent to the black box at most once.
//!
//! Keys are additive over positions, `key(x) = sum_k table[k][x_k]` (wrapping `u128`), so
//! the key of a full index is the sum of the keys of any prefix/suffix split of it: a Pi
//! block's entry key is `row_key + col_key`, O(1) per entry. While `prod(sizes)` fits in a
//! `u128` the table holds mixed-radix strides and keys are exact; beyond that it holds
//! random 128-bit words, making the key a 128-bit hash (collision odds ~ N^2 / 2^128).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use super::slots::{prefetch, SlotTable};
use crate::error::{Result, TtError};
use crate::rng::Rng;

/// How many keys ahead `fetch` prefetches their buckets: enough to overlap DRAM misses
/// (~100 ns each) with the lookups in between, few enough to stay in L1. 16 and 48 were
/// within noise of each other on `cross_bench` (ackley10: 0.19 and 0.20 s against 0.27 s
/// with `HashMap`, medians of 3); 32 lies between them, not measured apart.
const PREFETCH_AHEAD: usize = 32;

/// A hasher for `u128` keys that are already well spread or structured mixed-radix
/// numbers: one multiply-xorshift fold (SipHash would dominate the cache cost).
#[derive(Default)]
pub struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn write_u128(&mut self, k: u128) {
        let x = (k as u64) ^ ((k >> 64) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let x = (x ^ (x >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        self.0 = x ^ (x >> 29);
    }
}

/// A hash map keyed by index keys.
pub(crate) type KeyMap<V> = HashMap<u128, V, BuildHasherDefault<KeyHasher>>;

/// Per-position key tables (see the module doc).
#[derive(Clone, Debug)]
pub(crate) struct Keys {
    offsets: Vec<usize>,
    table: Vec<u128>,
}

impl Keys {
    /// Exact mixed-radix keys when `prod(sizes)` fits in a `u128`, random words otherwise.
    /// O(sum n_k).
    pub fn new(sizes: &[usize]) -> Self {
        let mut offsets = Vec::with_capacity(sizes.len() + 1);
        let mut total = 0;
        for &n in sizes {
            offsets.push(total);
            total += n;
        }
        offsets.push(total);
        let fits = sizes
            .iter()
            .try_fold(1u128, |p, &n| p.checked_mul(n as u128))
            .is_some();
        let mut table = vec![0u128; total];
        if fits {
            // Row-major strides: the last variable is the fastest.
            let mut stride = 1u128;
            for k in (0..sizes.len()).rev() {
                for v in 0..sizes[k] {
                    table[offsets[k] + v] = v as u128 * stride;
                }
                stride *= sizes[k] as u128;
            }
        } else {
            // A fixed seed: the hash is part of the cache's behaviour, not of the run.
            let mut rng = Rng::new(0x5EED_CAC4E);
            for w in &mut table {
                *w = ((rng.next_u64() as u128) << 64) | rng.next_u64() as u128;
            }
        }
        Keys { offsets, table }
    }

    /// Key of the partial index `idx` placed at positions `start..start + idx.len()`.
    /// O(len).
    #[inline]
    pub fn key(&self, start: usize, idx: &[u32]) -> u128 {
        idx.iter().enumerate().fold(0u128, |s, (t, &i)| {
            s.wrapping_add(self.table[self.offsets[start + t] + i as usize])
        })
    }

    /// Key of the single index `i` at position `k`.
    #[inline]
    pub fn single(&self, k: usize, i: usize) -> u128 {
        self.table[self.offsets[k] + i]
    }
}

/// The cache around the user's batched function `f`.
pub(crate) struct Cache<F> {
    pub keys: Keys,
    d: usize,
    map: SlotTable,
    values: Vec<f64>,
    max_abs: f64,
    calls: usize,
    f: F,
    req: Vec<u32>,
    out: Vec<f64>,
    slots: Vec<u32>,
}

impl<F> Cache<F>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    /// An empty cache for indices of the given sizes, its table sized for `expected`
    /// evaluations (a hint: it grows past them).
    pub fn new(sizes: &[usize], expected: usize, f: F) -> Self {
        Cache {
            keys: Keys::new(sizes),
            d: sizes.len(),
            map: SlotTable::with_capacity(expected),
            values: Vec::new(),
            max_abs: 0.0,
            calls: 0,
            f,
            req: Vec::new(),
            out: Vec::new(),
            slots: Vec::new(),
        }
    }

    /// Unique evaluations so far.
    pub fn evals(&self) -> usize {
        self.values.len()
    }

    /// Calls of `f` so far: each is one round a remote caller waits for.
    pub fn calls(&self) -> usize {
        self.calls
    }

    /// Largest `|f|` seen so far.
    pub fn max_abs(&self) -> f64 {
        self.max_abs
    }

    /// `dst[e] = f(index of entry e)` for the entries keyed by `keys`. Entries not cached
    /// (deduplicated within the batch too) are written by `write_index(e, buf)` into one
    /// request and sent to `f` in a single call. Errors: `f`'s own error, or
    /// `TtError::NonFinite` naming the first offending index. O(len) plus the call.
    pub fn fetch(
        &mut self,
        keys: &[u128],
        mut write_index: impl FnMut(usize, &mut [u32]),
        dst: &mut [f64],
    ) -> Result<()> {
        debug_assert_eq!(keys.len(), dst.len());
        let d = self.d;
        let first = self.values.len();
        self.req.clear();
        self.slots.clear();
        for (e, &k) in keys.iter().enumerate() {
            if let Some(&ahead) = keys.get(e + PREFETCH_AHEAD) {
                self.map.prefetch(ahead);
            }
            let slot = match self.map.find(k) {
                Ok(s) => s,
                Err(at) => {
                    let s = u32::try_from(self.values.len())
                        .ok()
                        .filter(|&s| s < u32::MAX)
                        .ok_or_else(|| TtError::Function("more than 2^32 - 1 cached evaluations".into()))?;
                    self.values.push(f64::NAN);
                    self.map.insert_at(at, k, s);
                    let at = self.req.len();
                    self.req.resize(at + d, 0);
                    write_index(e, &mut self.req[at..]);
                    s
                }
            };
            self.slots.push(slot);
        }
        let fresh = self.values.len() - first;
        if fresh > 0 {
            self.out.clear();
            self.out.resize(fresh, 0.0);
            self.calls += 1;
            (self.f)(&self.req, &mut self.out)?;
            for (j, &v) in self.out.iter().enumerate() {
                if !v.is_finite() {
                    return Err(TtError::NonFinite(format!(
                        "f({:?}) = {v}",
                        &self.req[j * d..(j + 1) * d]
                    )));
                }
                self.max_abs = self.max_abs.max(v.abs());
            }
            self.values[first..].copy_from_slice(&self.out);
        }
        // The slots of cached entries are scattered over a values array far larger than
        // the CPU caches: their loads are started ahead, as the buckets' were.
        for (e, o) in dst.iter_mut().enumerate() {
            if let Some(&ahead) = self.slots.get(e + PREFETCH_AHEAD) {
                prefetch(&self.values[ahead as usize]);
            }
            *o = self.values[self.slots[e] as usize];
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_split_invariant_and_exact() {
        let sizes = [3, 5, 4];
        let k = Keys::new(&sizes);
        assert_eq!(k.key(0, &[2, 4, 3]), (2 * 20 + 4 * 4 + 3) as u128);
        assert_eq!(
            k.key(0, &[2, 4]).wrapping_add(k.key(2, &[3])),
            k.key(0, &[2, 4, 3])
        );
        let big = vec![100usize; 30];
        let h = Keys::new(&big);
        let x: Vec<u32> = (0..30).map(|i| (i * 7 % 100) as u32).collect();
        assert_eq!(h.key(0, &x[..11]).wrapping_add(h.key(11, &x[11..])), h.key(0, &x));
        let mut y = x.clone();
        y.swap(0, 1);
        assert_ne!(h.key(0, &x), h.key(0, &y));
    }

    #[test]
    fn fetch_deduplicates_and_checks_finiteness() {
        let sizes = [4, 4];
        let mut calls = Vec::new();
        let mut c = Cache::new(&sizes, 0, |idx: &[u32], out: &mut [f64]| {
            calls.push(out.len());
            for (o, p) in out.iter_mut().zip(idx.chunks(2)) {
                *o = if p == [3, 3] {
                    f64::NAN
                } else {
                    (p[0] * 4 + p[1]) as f64
                };
            }
            Ok(())
        });
        let pts = [[1u32, 2], [1, 2], [0, 3]];
        let keys: Vec<u128> = pts.iter().map(|p| c.keys.key(0, p)).collect();
        let mut out = [0.0; 3];
        c.fetch(&keys, |e, buf| buf.copy_from_slice(&pts[e]), &mut out)
            .unwrap();
        assert_eq!(out, [6.0, 6.0, 3.0]);
        assert_eq!(c.evals(), 2);
        c.fetch(&keys, |e, buf| buf.copy_from_slice(&pts[e]), &mut out)
            .unwrap();
        assert_eq!(c.evals(), 2);
        let bad = [c.keys.key(0, &[3, 3])];
        let e = c.fetch(&bad, |_, buf| buf.copy_from_slice(&[3, 3]), &mut out[..1]);
        assert!(matches!(e, Err(TtError::NonFinite(_))));
        drop(c);
        assert_eq!(calls, vec![2, 1]);
    }
}
