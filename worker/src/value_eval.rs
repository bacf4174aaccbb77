//! V as the max backup and the lookahead polish evaluate it: through the node tables of
//! one split of its TT ([`tt::split_eval`]) where both tables are small, else by the
//! row-vector contraction. (The policy-backup and advantage kernels keep the contraction:
//! see [`crate::kernels`].)
//!
//! Why: the max backup evaluates V at `n_a` next states per state (cart-pole: 21 actions,
//! about 14 M values per value cross), and with V's ranks 10/35/40 over four 100-node
//! variables the contraction costs about 7,200 multiply-adds a point, the tables 315.
//!
//! Determinism: the choice depends on V alone (its sizes and ranks against
//! [`MAX_TABLE_ENTRIES`]), never on a batch or a thread, so a value is the same whatever
//! batch or process computes it (in process and on any worker). The tables are built once
//! per V and kept in a small process-wide cache ([`CACHED_TABLES`] entries), found again by
//! comparing the function bit for bit (O(parameters), far below one batch's work).

use std::sync::{Arc, Mutex};

use tt::function::EvalScratch;
use tt::split_eval::{SplitEval, SplitScratch};
use tt::TtFunction;

/// At most this many numbers in either table of a split (8 MiB each).
pub const MAX_TABLE_ENTRIES: usize = 1 << 20;

/// Tables kept for this many functions, the most recently used first.
pub const CACHED_TABLES: usize = 4;

static TABLES: Mutex<Vec<Arc<SplitEval>>> = Mutex::new(Vec::new());

/// `f` with its tables when it has them (see the module doc).
#[derive(Clone, Debug)]
pub struct ValueEval<'f> {
    function: &'f TtFunction,
    tables: Option<Arc<SplitEval>>,
}

/// Reusable buffers of [`ValueEval`]'s evaluations; one per thread.
#[derive(Clone, Debug, Default)]
pub struct ValueScratch {
    split: SplitScratch,
    rows: EvalScratch,
}

impl<'f> ValueEval<'f> {
    /// `f`, with its tables from the cache or built now when a split fits. Cost: a bit
    /// comparison per cached entry, and on a miss the build (see [`SplitEval::new`]).
    pub fn new(f: &'f TtFunction) -> Self {
        ValueEval {
            function: f,
            tables: tables_of(f),
        }
    }

    /// `f` with tables found before by [`ValueEval::tables`] for the same `f` (no lookup).
    pub fn with_tables(f: &'f TtFunction, tables: Option<Arc<SplitEval>>) -> Self {
        debug_assert!(tables.as_ref().is_none_or(|t| t.is_for(f)));
        ValueEval { function: f, tables }
    }

    /// The tables, to keep with the function.
    pub fn tables(&self) -> Option<Arc<SplitEval>> {
        self.tables.clone()
    }

    /// `V(x)`, `x.len() == d`. Nothing allocated once the scratch has grown.
    #[inline]
    pub fn eval(&self, x: &[f64], s: &mut ValueScratch) -> f64 {
        match &self.tables {
            Some(t) => t.eval_with(x, &mut s.split),
            None => self.function.eval_with(x, &mut s.rows),
        }
    }
}

/// The cached tables of `f`, built and cached on a miss; `None` when no split fits.
fn tables_of(f: &TtFunction) -> Option<Arc<SplitEval>> {
    // A poisoned lock only means another thread panicked mid-update of a plain Vec.
    let lock = || TABLES.lock().unwrap_or_else(|e| e.into_inner());
    {
        let mut cache = lock();
        if let Some(i) = cache.iter().position(|t| t.is_for(f)) {
            let t = cache.remove(i);
            cache.insert(0, t.clone());
            return Some(t);
        }
    }
    // Built outside the lock; two threads may both build the same tables (same result).
    let t = Arc::new(SplitEval::new(f, MAX_TABLE_ENTRIES)?);
    let mut cache = lock();
    cache.insert(0, t.clone());
    cache.truncate(CACHED_TABLES);
    Some(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tt::tensor_train::{Core, TensorTrain};
    use tt::{Grid, Interp};

    fn function(n: usize, seed: f64) -> TtFunction {
        let c = |r0, r1, k: f64| {
            Core::from_fn(r0, n, r1, |a, i, b| ((a + 2 * i + 3 * b) as f64 * k + seed).sin())
        };
        let tt = TensorTrain::new(vec![c(1, 3, 0.7), c(3, 4, 1.3), c(4, 1, 0.4)]).unwrap();
        let grids = (0..3).map(|_| Grid::uniform(-1.0, 1.0, n).unwrap()).collect();
        TtFunction::with_interp(tt, grids, Interp::Linear).unwrap()
    }

    /// Small functions get tables, found again in the cache for an equal function and not
    /// for another; values agree with the contraction, which `with_tables(f, None)` is.
    #[test]
    fn tables_are_cached_by_content_and_agree_with_the_contraction() {
        let (f, g) = (function(9, 0.1), function(9, 0.2));
        let a = ValueEval::new(&f);
        let t = a.tables().expect("a 3-variable function of 9 nodes fits");
        let f2 = f.clone();
        assert!(Arc::ptr_eq(&t, &ValueEval::new(&f2).tables().unwrap()));
        assert!(!Arc::ptr_eq(&t, &ValueEval::new(&g).tables().unwrap()));
        let rows = ValueEval::with_tables(&f, None);
        let mut s = ValueScratch::default();
        for k in 0..50 {
            let x = [(k as f64 * 0.37).sin(), (k / 3) as f64 * 0.1 - 1.1, 0.3];
            let want = f.eval(&x).unwrap();
            let v = a.eval(&x, &mut s);
            assert!((v - want).abs() < 1e-12, "{v} vs {want}");
            assert_eq!(rows.eval(&x, &mut s).to_bits(), want.to_bits());
        }
    }
}
