//! The one matrix product of the batched beam, with a fixed rounding.
//!
//! `out[r + ldo c] = sum_k a[r + lda k] * b[off(c) + k]` for `r < lda`, `c < ncols`, where
//! `off(c) = first + stride * c`: `a` is column-major with its rows padded to a multiple
//! of 4 (zero rows give zero outputs), each column of `b` is contiguous in `k`. That covers
//! the beam's products with a core's right unfolding (`first = 0`, `stride = r0`) and with
//! a Gram table (`stride = kdim`).
//!
//! Every output is the fused multiply-add chain `acc = fma(a_k, b_k, acc)` over `k` in
//! increasing order from `acc = 0`, whatever the number of rows, the block it falls in or
//! the instruction set: the AVX2/FMA path and the portable one give the same bits. So a
//! state's beam does not depend on which other states share its batch (a policy is the
//! same for any batch split, thread count or worker count), which a general GEMM (its
//! blocking and kernels chosen by shape) does not promise.
//!
//! Cost: `lda * ncols * kdim` multiply-adds; on AVX2 an 8 x 6 register tile (12
//! accumulators) keeps both FMA units busy. Where the CPU has AVX-512 (e.g. AMD Zen 5,
//! whose FMA units are 512 bits wide), tiles of up to 24 x 8 (24 accumulators of 8 lanes)
//! do twice the multiply-adds per instruction; each lane is the same fused multiply-add,
//! so the bits are those of the other paths (checked by the tests on every path the test
//! machine has).

/// See the module docs. Panics if a slice is too short for the shapes (a bug of the
/// caller, which sizes every buffer).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    a: &[f64],
    lda: usize,
    kdim: usize,
    b: &[f64],
    first: usize,
    stride: usize,
    ncols: usize,
    out: &mut [f64],
    ldo: usize,
) {
    assert!(
        lda.is_multiple_of(4) && ldo >= lda,
        "rows padded to 4 ({lda}), ldo {ldo}"
    );
    assert!(a.len() >= lda * kdim && out.len() >= ldo * ncols.saturating_sub(1) + lda);
    if ncols == 0 || lda == 0 {
        return;
    }
    assert!(b.len() >= first + stride * (ncols - 1) + kdim);
    gemm_on(Isa::best(), a, lda, kdim, b, first, stride, ncols, out, ldo);
}

/// The instruction sets [`gemm`] has a path for, narrowest first; every path gives the
/// same bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Isa {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// The widest path this CPU runs. Called on every [`gemm`], so it allocates nothing
    /// (`std` caches the feature detection).
    fn best() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                if std::is_x86_feature_detected!("avx512f") {
                    return Isa::Avx512;
                }
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    /// Every path this CPU runs, narrowest first (each path needs the narrower ones'
    /// features too).
    #[cfg(test)]
    fn available() -> Vec<Isa> {
        let all = [
            Isa::Portable,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512,
        ];
        let best = Isa::best();
        all.into_iter().filter(|&i| i <= best).collect()
    }
}

/// [`gemm`] on the path `isa`, which the caller checked this CPU has, with the bounds
/// [`gemm`] asserts.
#[allow(clippy::too_many_arguments)]
fn gemm_on(
    isa: Isa,
    a: &[f64],
    lda: usize,
    kdim: usize,
    b: &[f64],
    first: usize,
    stride: usize,
    ncols: usize,
    out: &mut [f64],
    ldo: usize,
) {
    match isa {
        Isa::Portable => portable(a, lda, kdim, b, first, stride, ncols, out, ldo),
        // SAFETY (both): the caller took `isa` from [`Isa::best`] (or a narrower one), so
        // the features are present; every access is within the bounds [`gemm`] asserted.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { avx::gemm(a, lda, kdim, b, first, stride, ncols, out, ldo) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { avx512::gemm(a, lda, kdim, b, first, stride, ncols, out, ldo) },
    }
}

#[allow(clippy::too_many_arguments)]
fn portable(
    a: &[f64],
    lda: usize,
    kdim: usize,
    b: &[f64],
    first: usize,
    stride: usize,
    ncols: usize,
    out: &mut [f64],
    ldo: usize,
) {
    for c in 0..ncols {
        let col = &b[first + stride * c..first + stride * c + kdim];
        for r in 0..lda {
            let mut acc = 0.0f64;
            for (k, &bk) in col.iter().enumerate() {
                acc = a[r + lda * k].mul_add(bk, acc);
            }
            out[r + ldo * c] = acc;
        }
    }
}

/// `out[j] = sum_k x[k] * t[k r1 + j]` for `j < r1` (`t` row-major `r0 x r1`, `r0 =
/// x.len()`), each output the FMA chain over `k` in order from 0, as in [`gemm`]. The
/// beam's kept children at Gram sites: `r0 r1` multiply-adds.
pub(crate) fn row_times_matrix(x: &[f64], t: &[f64], r1: usize, out: &mut [f64]) {
    let r0 = x.len();
    assert!(t.len() >= r0 * r1 && out.len() >= r1);
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the features are present; accesses are within the asserted bounds.
            unsafe { avx::row_times_matrix(x, t, r1, out) };
            return;
        }
    }
    out[..r1].fill(0.0);
    for (k, &xk) in x.iter().enumerate() {
        for (o, &tk) in out[..r1].iter_mut().zip(&t[k * r1..(k + 1) * r1]) {
            *o = xk.mul_add(tk, *o);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::*;

    /// Columns per register tile.
    const NR: usize = 6;
    /// Length of a block along `k`.
    const KC: usize = 256;

    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm(
        a: &[f64],
        lda: usize,
        kdim: usize,
        b: &[f64],
        first: usize,
        stride: usize,
        ncols: usize,
        out: &mut [f64],
        ldo: usize,
    ) {
        let (pa, pb, po) = (a.as_ptr(), b.as_ptr(), out.as_mut_ptr());
        // Blocks of KC along k keep a tile's operands in L1; a later block resumes each
        // chain from the stored partial sum, so the rounding is unchanged.
        let mut k0 = 0;
        while k0 < kdim {
            let kc = KC.min(kdim - k0);
            let resume = k0 > 0;
            let mut c = 0;
            while c < ncols {
                let nc = NR.min(ncols - c);
                let pbc = pb.add(first + stride * c + k0);
                let mut r = 0;
                while r + 8 <= lda {
                    let pak = pa.add(r + lda * k0);
                    tile::<2>(pak, lda, kc, pbc, stride, nc, po.add(r + ldo * c), ldo, resume);
                    r += 8;
                }
                if r < lda {
                    let pak = pa.add(r + lda * k0);
                    tile::<1>(pak, lda, kc, pbc, stride, nc, po.add(r + ldo * c), ldo, resume);
                }
                c += nc;
            }
            k0 += kc;
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn row_times_matrix(x: &[f64], t: &[f64], r1: usize, out: &mut [f64]) {
        let pt = t.as_ptr();
        let mut j = 0;
        while j + 16 <= r1 {
            let mut acc = [_mm256_setzero_pd(); 4];
            for (k, &xk) in x.iter().enumerate() {
                let xv = _mm256_set1_pd(xk);
                for (v, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_fmadd_pd(xv, _mm256_loadu_pd(pt.add(k * r1 + j + 4 * v)), *a);
                }
            }
            for (v, a) in acc.iter().enumerate() {
                _mm256_storeu_pd(out.as_mut_ptr().add(j + 4 * v), *a);
            }
            j += 16;
        }
        while j + 4 <= r1 {
            let mut acc = _mm256_setzero_pd();
            for (k, &xk) in x.iter().enumerate() {
                acc = _mm256_fmadd_pd(_mm256_set1_pd(xk), _mm256_loadu_pd(pt.add(k * r1 + j)), acc);
            }
            _mm256_storeu_pd(out.as_mut_ptr().add(j), acc);
            j += 4;
        }
        for (jj, o) in out.iter_mut().enumerate().take(r1).skip(j) {
            let mut acc = 0.0f64;
            for (k, &xk) in x.iter().enumerate() {
                acc = xk.mul_add(t[k * r1 + jj], acc);
            }
            *o = acc;
        }
    }

    /// `4 MV` rows times `nc <= NR` columns.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    #[inline]
    unsafe fn tile<const MV: usize>(
        pa: *const f64,
        lda: usize,
        kdim: usize,
        pb: *const f64,
        stride: usize,
        nc: usize,
        po: *mut f64,
        ldo: usize,
        resume: bool,
    ) {
        if nc == NR {
            tile_n::<MV, NR>(pa, lda, kdim, pb, stride, po, ldo, resume);
        } else {
            for j in 0..nc {
                tile_n::<MV, 1>(
                    pa,
                    lda,
                    kdim,
                    pb.add(stride * j),
                    stride,
                    po.add(ldo * j),
                    ldo,
                    resume,
                );
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    #[inline]
    unsafe fn tile_n<const MV: usize, const N: usize>(
        pa: *const f64,
        lda: usize,
        kdim: usize,
        pb: *const f64,
        stride: usize,
        po: *mut f64,
        ldo: usize,
        resume: bool,
    ) {
        let mut acc = [[_mm256_setzero_pd(); N]; MV];
        if resume {
            for (v, row) in acc.iter_mut().enumerate() {
                for (j, x) in row.iter_mut().enumerate() {
                    *x = _mm256_loadu_pd(po.add(4 * v + ldo * j));
                }
            }
        }
        for k in 0..kdim {
            let mut av = [_mm256_setzero_pd(); MV];
            for (v, x) in av.iter_mut().enumerate() {
                *x = _mm256_loadu_pd(pa.add(4 * v + lda * k));
            }
            // Register-tile loops over constant bounds: indices, not iterators, unroll.
            #[allow(clippy::needless_range_loop)]
            for j in 0..N {
                let bj = _mm256_broadcast_sd(&*pb.add(stride * j + k));
                for v in 0..MV {
                    acc[v][j] = _mm256_fmadd_pd(av[v], bj, acc[v][j]);
                }
            }
        }
        for (v, row) in acc.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                _mm256_storeu_pd(po.add(4 * v + ldo * j), *x);
            }
        }
    }
}

/// The AVX-512 path of [`gemm`]: the AVX2 path's blocking with 8-lane registers. Row
/// tiles of 24, 16 and 8 rows, then a masked tile for a last 4 (rows are padded to 4);
/// column tiles of [`avx512::NR`].
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// Columns per register tile: 3 x 8 accumulators at the widest, plus 3 row loads and
    /// a broadcast, within the 32 registers.
    pub(super) const NR: usize = 8;
    /// Length of a block along `k` (as the AVX2 path).
    const KC: usize = 256;

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm(
        a: &[f64],
        lda: usize,
        kdim: usize,
        b: &[f64],
        first: usize,
        stride: usize,
        ncols: usize,
        out: &mut [f64],
        ldo: usize,
    ) {
        let (pa, pb, po) = (a.as_ptr(), b.as_ptr(), out.as_mut_ptr());
        let mut k0 = 0;
        while k0 < kdim {
            let kc = KC.min(kdim - k0);
            let resume = k0 > 0;
            let mut c = 0;
            while c < ncols {
                let nc = NR.min(ncols - c);
                let pbc = pb.add(first + stride * c + k0);
                let mut r = 0;
                while r + 24 <= lda {
                    let t = (pa.add(r + lda * k0), po.add(r + ldo * c));
                    tile::<3>(t.0, lda, kc, pbc, stride, nc, t.1, ldo, resume, 0xff);
                    r += 24;
                }
                let t = (pa.add(r + lda * k0), po.add(r + ldo * c));
                match lda - r {
                    0 => {}
                    4 => tile::<1>(t.0, lda, kc, pbc, stride, nc, t.1, ldo, resume, 0x0f),
                    8 => tile::<1>(t.0, lda, kc, pbc, stride, nc, t.1, ldo, resume, 0xff),
                    12 => tile::<2>(t.0, lda, kc, pbc, stride, nc, t.1, ldo, resume, 0x0f),
                    16 => tile::<2>(t.0, lda, kc, pbc, stride, nc, t.1, ldo, resume, 0xff),
                    _ => tile::<3>(t.0, lda, kc, pbc, stride, nc, t.1, ldo, resume, 0x0f),
                }
                c += nc;
            }
            k0 += kc;
        }
    }

    /// `8 MV` rows (the last register's lanes masked by `last`) times `nc <= NR` columns.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    #[inline]
    unsafe fn tile<const MV: usize>(
        pa: *const f64,
        lda: usize,
        kdim: usize,
        pb: *const f64,
        stride: usize,
        nc: usize,
        po: *mut f64,
        ldo: usize,
        resume: bool,
        last: __mmask8,
    ) {
        if nc == NR {
            tile_n::<MV, NR>(pa, lda, kdim, pb, stride, po, ldo, resume, last);
        } else {
            for j in 0..nc {
                let (pbj, poj) = (pb.add(stride * j), po.add(ldo * j));
                tile_n::<MV, 1>(pa, lda, kdim, pbj, stride, poj, ldo, resume, last);
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    #[inline]
    unsafe fn tile_n<const MV: usize, const N: usize>(
        pa: *const f64,
        lda: usize,
        kdim: usize,
        pb: *const f64,
        stride: usize,
        po: *mut f64,
        ldo: usize,
        resume: bool,
        last: __mmask8,
    ) {
        // Lanes past `last` read and write nothing (masked); they hold zeros.
        let mask = |v: usize| if v + 1 == MV { last } else { 0xff };
        let mut acc = [[_mm512_setzero_pd(); N]; MV];
        if resume {
            for (v, row) in acc.iter_mut().enumerate() {
                for (j, x) in row.iter_mut().enumerate() {
                    *x = _mm512_maskz_loadu_pd(mask(v), po.add(8 * v + ldo * j));
                }
            }
        }
        for k in 0..kdim {
            let mut av = [_mm512_setzero_pd(); MV];
            for (v, x) in av.iter_mut().enumerate() {
                *x = _mm512_maskz_loadu_pd(mask(v), pa.add(8 * v + lda * k));
            }
            // Register-tile loops over constant bounds: indices, not iterators, unroll.
            #[allow(clippy::needless_range_loop)]
            for j in 0..N {
                let bj = _mm512_set1_pd(*pb.add(stride * j + k));
                for v in 0..MV {
                    acc[v][j] = _mm512_fmadd_pd(av[v], bj, acc[v][j]);
                }
            }
        }
        for (v, row) in acc.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                _mm512_mask_storeu_pd(po.add(8 * v + ldo * j), mask(v), *x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Every path gives the portable loop's bits, for any row padding and column tail; a
    /// row's outputs do not depend on the other rows.
    #[test]
    fn all_paths_match_the_fma_chain_bit_for_bit() {
        let mut rng = Rng::new(5);
        for case in 0..60 {
            // Up to 64 rows: every AVX-512 row tile (24, 16, 8, masked 4) and its tails.
            let lda = 4 * (1 + rng.below(16));
            let kdim = 1 + rng.below(600);
            let ncols = 1 + rng.below(40);
            let stride = kdim + rng.below(3);
            let first = rng.below(4);
            let a: Vec<f64> = (0..lda * kdim).map(|_| rng.normal()).collect();
            let b: Vec<f64> = (0..first + stride * ncols + kdim).map(|_| rng.normal()).collect();
            let ldo = lda + rng.below(3);
            let mut fast = vec![f64::NAN; ldo * ncols];
            let mut slow = vec![f64::NAN; ldo * ncols];
            portable(&a, lda, kdim, &b, first, stride, ncols, &mut slow, ldo);
            // Each path this machine has, not only the one `gemm` picks.
            for isa in Isa::available() {
                let mut out = vec![f64::NAN; ldo * ncols];
                gemm_on(isa, &a, lda, kdim, &b, first, stride, ncols, &mut out, ldo);
                for (q, (x, y)) in out.iter().zip(&slow).enumerate() {
                    // Padding between rows (ldo > lda) stays untouched (NaN).
                    assert_eq!(x.to_bits(), y.to_bits(), "case {case} {isa:?} at {q}");
                }
            }
            gemm(&a, lda, kdim, &b, first, stride, ncols, &mut fast, ldo);
            for c in 0..ncols {
                for r in 0..lda {
                    let (x, y) = (fast[r + ldo * c], slow[r + ldo * c]);
                    assert_eq!(x.to_bits(), y.to_bits(), "case {case} ({r}, {c})");
                    let dot: f64 = (0..kdim)
                        .map(|k| a[r + lda * k] * b[first + stride * c + k])
                        .sum();
                    assert!((x - dot).abs() <= 1e-12 * (1.0 + dot.abs()), "case {case}");
                }
            }
            // A row times a row-major matrix: the same chains.
            let x: Vec<f64> = (0..kdim).map(|k| a[lda * k]).collect();
            let t: Vec<f64> = (0..kdim * ncols)
                .map(|q| b[first + stride * (q % ncols) + q / ncols])
                .collect();
            let mut row = vec![0.0; ncols];
            row_times_matrix(&x, &t, ncols, &mut row);
            for c in 0..ncols {
                assert_eq!(
                    row[c].to_bits(),
                    fast[ldo * c].to_bits(),
                    "case {case} column {c}"
                );
            }
            // Row 0 alone (padded with zero rows) gives the same bits.
            let mut a1 = vec![0.0; 4 * kdim];
            for k in 0..kdim {
                a1[4 * k] = a[lda * k];
            }
            let mut one = vec![0.0; 4 * ncols];
            gemm(&a1, 4, kdim, &b, first, stride, ncols, &mut one, 4);
            for c in 0..ncols {
                assert_eq!(one[4 * c].to_bits(), fast[ldo * c].to_bits(), "case {case}");
            }
        }
    }
}
