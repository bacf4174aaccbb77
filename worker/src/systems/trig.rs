//! `sin` and `cos` together without a libm call, for the hot loops of system steps.
//!
//! Cart-pole's held model takes 10 steps per evaluation and each needs `sin theta` and
//! `cos theta`: glibc's `sincos` was a fifth of a cart-pole training (`perf`, session 12).
//! Here: a three-part Cody-Waite reduction by `pi/2` (Cephes' constants, the first two
//! parts exact in products with small quadrant numbers) and Cephes' minimax polynomials
//! on `[-pi/4, pi/4]`, the quadrant chosen by selects rather than branches. Plain IEEE
//! operations (no fused multiply-add, which Rust never contracts), so the same bits on
//! every machine. Within 2 ulp of glibc over the angles a system sees (the test), not
//! equal to it bit for bit: a system that switches to it changes its policy files.
// The constants as Cephes prints them (more digits than a double holds; they round to
// its doubles).
#![allow(clippy::excessive_precision)]

/// Beyond this `|x|` the reduction loses digits: libm then.
const FAST_LIMIT: f64 = 1e5;

/// `pi/2` in three parts (twice Cephes' `DP1`, `DP2`, `DP3`).
const PIO2_1: f64 = 1.570_796_251_296_997_070_31;
const PIO2_2: f64 = 7.549_789_415_861_596_353_35e-8;
const PIO2_3: f64 = 5.390_302_858_158_119_052_90e-15;

/// Cephes' `sin` coefficients (highest power first): `sin z = z + z^3 S(z^2)`.
const SIN: [f64; 6] = [
    1.589_623_015_765_465_680_60e-10,
    -2.505_074_776_285_780_728_66e-8,
    2.755_731_362_138_572_452_13e-6,
    -1.984_126_982_958_953_859_96e-4,
    8.333_333_333_322_118_588_78e-3,
    -1.666_666_666_666_663_072_95e-1,
];
/// Cephes' `cos` coefficients: `cos z = 1 - z^2 / 2 + z^4 C(z^2)`.
const COS: [f64; 6] = [
    -1.135_853_652_138_768_173_00e-11,
    2.087_570_084_197_473_167_78e-9,
    -2.755_731_417_929_673_881_12e-7,
    2.480_158_728_885_170_453_48e-5,
    -1.388_888_888_887_305_641_16e-3,
    4.166_666_666_666_659_292_18e-2,
];

#[inline]
fn horner(c: &[f64; 6], t: f64) -> f64 {
    c.iter().fold(0.0, |acc, &k| acc * t + k)
}

/// `(sin x, cos x)`. O(1): about 30 flops for `|x| <= 1e5`, libm's `sin_cos` beyond (and
/// for NaN and infinities, which it maps to NaN).
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if x.abs() <= FAST_LIMIT {
        reduced(x)
    } else {
        x.sin_cos()
    }
}

/// [`sin_cos`] of every `x[j]` into `sin[j]`, `cos[j]` (equal lengths): the same bits,
/// in a loop without branches (so the compiler vectorises it) when every `|x| <= 1e5`;
/// 8 lanes wide where the CPU has AVX-512, 4 where it has AVX2 (plain IEEE adds and
/// multiplies there too, so the same bits). O(n).
pub fn sin_cos_slice(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if super::has_avx512() {
            // SAFETY: the CPU has the features (checked just above).
            return unsafe { sin_cos_slice_avx512(x, sin, cos) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { sin_cos_slice_avx2(x, sin, cos) };
        }
    }
    sin_cos_slice_portable(x, sin, cos)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl")]
unsafe fn sin_cos_slice_avx512(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    sin_cos_slice_portable(x, sin, cos)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sin_cos_slice_avx2(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    sin_cos_slice_portable(x, sin, cos)
}

/// [`sin_cos_slice`] compiled for the caller's target features (for callers that are
/// themselves compiled for AVX2).
#[inline(always)]
pub(crate) fn sin_cos_slice_portable(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    let (sin, cos) = (&mut sin[..x.len()], &mut cos[..x.len()]);
    if x.iter().all(|v| v.abs() <= FAST_LIMIT) {
        for ((&v, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
            (*s, *c) = reduced(v);
        }
    } else {
        for ((&v, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
            (*s, *c) = sin_cos(v);
        }
    }
}

/// The reduction and polynomials for `|x| <= 1e5`, branch-free: the quadrant's two low
/// bits come from the rounded `x 2/pi` itself, and swap and signs are bit masks.
#[inline(always)]
fn reduced(x: f64) -> (f64, f64) {
    // Round to nearest by the 1.5 * 2^52 trick (exact for |x 2/pi| < 2^51; `round` is a
    // libm call on the baseline x86-64 target); `t`'s last bits are then q mod 4.
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    let t = x * std::f64::consts::FRAC_2_PI + SHIFT;
    let q = t - SHIFT;
    let z = ((x - q * PIO2_1) - q * PIO2_2) - q * PIO2_3;
    let zz = z * z;
    let s = (z + z * zz * horner(&SIN, zz)).to_bits();
    let c = (1.0 - 0.5 * zz + zz * zz * horner(&COS, zz)).to_bits();
    // x = q pi/2 + z: quadrant k = q mod 4 rotates (sin z, cos z) by k quarter turns:
    // odd k swaps them, the sine's sign flips for k = 2, 3, the cosine's for k = 1, 2.
    let k = t.to_bits();
    let swap = (k & 1).wrapping_neg();
    let a = (s & !swap) | (c & swap);
    let b = (c & !swap) | (s & swap);
    let sin = a ^ ((k & 2) << 62);
    let cos = b ^ ((k.wrapping_add(1) & 2) << 62);
    (f64::from_bits(sin), f64::from_bits(cos))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Within 2 ulp (of 1) of glibc from -4 pi to 4 pi and at the quadrant edges; libm's
    /// own values beyond the fast range and for non-finite input.
    #[test]
    fn sin_cos_is_within_two_ulp_of_libm() {
        use std::f64::consts::PI;
        let mut rng = tt::rng::Rng::new(0x2545_f491);
        let draws = (0..1_000_000).map(|_| rng.range(-4.0 * PI, 4.0 * PI));
        let edges = (-16..=16).flat_map(|j| {
            let e = j as f64 * PI / 4.0;
            [e, e.next_up(), e.next_down()]
        });
        let mut worst = 0.0f64;
        for t in draws.chain(edges).chain([0.0, -0.0, 1e-300, 99_999.0]) {
            let (s, c) = sin_cos(t);
            let (ws, wc) = t.sin_cos();
            worst = worst.max((s - ws).abs()).max((c - wc).abs());
            assert!(
                (s - ws).abs() <= 2.0 * f64::EPSILON && (c - wc).abs() <= 2.0 * f64::EPSILON,
                "{t}: ({s}, {c}) vs ({ws}, {wc})"
            );
        }
        assert!(
            worst > 0.0,
            "identical to libm everywhere: the test would not see a change"
        );
        let xs: Vec<f64> = (0..101).map(|j| (j as f64 - 50.0) * 0.13).collect();
        let (mut s, mut c) = (vec![0.0; 101], vec![0.0; 101]);
        for big in [false, true] {
            let mut xs = xs.clone();
            if big {
                xs[7] = 3e6;
            }
            // The dispatched (widest) build, then the AVX2 one where the CPU has it.
            type SliceFn = fn(&[f64], &mut [f64], &mut [f64]);
            let mut builds: Vec<(&str, SliceFn)> = vec![("dispatched", sin_cos_slice)];
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: pushed only where the CPU has AVX2.
                builds.push(("avx2", |x, s, c| unsafe { sin_cos_slice_avx2(x, s, c) }));
            }
            for (name, build) in builds {
                build(&xs, &mut s, &mut c);
                for (j, &t) in xs.iter().enumerate() {
                    let (ws, wc) = sin_cos(t);
                    assert_eq!(
                        (s[j].to_bits(), c[j].to_bits()),
                        (ws.to_bits(), wc.to_bits()),
                        "{name} slice at {t}"
                    );
                }
            }
        }
        for t in [1e6, -3e7, f64::INFINITY, f64::NAN] {
            let (s, c) = sin_cos(t);
            let (ws, wc) = t.sin_cos();
            assert_eq!((s.to_bits(), c.to_bits()), (ws.to_bits(), wc.to_bits()), "{t}");
        }
    }
}
