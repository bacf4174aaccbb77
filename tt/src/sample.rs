//! Exact sampling from the TT distribution `Pr(x) ∝ T(x)^2` (paper eq. 11, A.8,
//! Algorithm 3).
//!
//! After right-orthogonalisation the `beta` matrices of Algorithm 3 are identities, so the
//! marginal of a prefix is the squared norm of its row vector: each site is a multinomial
//! over `p(i) = |phi G_k[:, i, :]|^2`, and the chosen child becomes the next row vector.
//! The same loop started from a conditioned row vector samples a conditional.

use crate::error::{ensure_shape, Result, TtError};
use crate::ortho::right_orthogonalize;
use crate::rng::Rng;
use crate::tensor_train::{dot, TensorTrain};

/// A right-orthogonalised TT ready for repeated sampling.
#[derive(Clone, Debug)]
pub struct Sampler {
    tt: TensorTrain,
}

impl Sampler {
    /// Right-orthogonalises a copy of `tt`. O(d n r^3).
    pub fn new(tt: &TensorTrain) -> Self {
        let mut tt = tt.clone();
        right_orthogonalize(&mut tt);
        Sampler { tt }
    }

    /// The orthogonalised TT (the same tensor). Conditioned row vectors for
    /// [`Self::sample_from`] must be prefix vectors of this TT, not of the original.
    pub fn tt(&self) -> &TensorTrain {
        &self.tt
    }

    /// `n` samples of all `d` variables, row-major. O(n d n_k r^2); errors on a zero TT.
    pub fn sample(&self, n: usize, rng: &mut Rng) -> Result<Vec<u32>> {
        let mut out = vec![0; n * self.tt.dim()];
        self.sample_from(&[1.0], n, rng, &mut out)?;
        Ok(out)
    }

    /// `n` samples of variables `m..d` given a row vector `row` of length `r_m` (the first
    /// `m` variables conditioned, e.g. `tt().prefix_vector(&idx)`), drawn from
    /// `Pr(x_{m..d} | prefix) ∝ (row G_{m+1}[x_{m+1}] ... G_d[x_d])^2`. The prefix length
    /// `m` is the one whose right rank equals `row.len()` and `out.len() / n`; writes
    /// `n (d - m)` indices row-major. Errors if the conditional is zero.
    /// O(n sum_{k>m} n_k r^2); allocates only rank- and size-sized buffers.
    pub fn sample_from(&self, row: &[f64], n: usize, rng: &mut Rng, out: &mut [u32]) -> Result<()> {
        let d = self.tt.dim();
        ensure_shape!(
            n > 0 && (out.len() / n) * n == out.len() && (1..=d).contains(&(out.len() / n)),
            "{} output slots for {n} samples of a TT of dimension {d}",
            out.len()
        );
        let free = out.len() / n;
        let cores = &self.tt.cores()[d - free..];
        ensure_shape!(
            row.len() == cores[0].r0,
            "row vector of length {}, expected {} for {free} free variables",
            row.len(),
            cores[0].r0
        );
        let rmax = self.tt.max_rank();
        let nmax = cores.iter().map(|c| c.n).max().unwrap_or(1);
        let mut phi = vec![0.0; rmax];
        let mut prod = vec![0.0; nmax * rmax];
        let mut p = vec![0.0; nmax];
        for sample in out.chunks_exact_mut(free) {
            phi[..row.len()].copy_from_slice(row);
            for (c, o) in cores.iter().zip(sample.iter_mut()) {
                let (r0, nk, r1) = (c.r0, c.n, c.r1);
                // prod[i + n b] = (phi G[:, i, b]): one pass over the right unfolding.
                for (col, x) in prod[..nk * r1].iter_mut().enumerate() {
                    *x = dot(&phi[..r0], &c.data[r0 * col..r0 * (col + 1)]);
                }
                p[..nk].fill(0.0);
                for b in 0..r1 {
                    for (pi, &x) in p[..nk].iter_mut().zip(&prod[nk * b..nk * (b + 1)]) {
                        *pi += x * x;
                    }
                }
                let total: f64 = p[..nk].iter().sum();
                if !(total > 0.0 && total.is_finite()) {
                    return Err(TtError::InvalidArgument(format!(
                        "cannot sample: the conditional distribution has total mass {total}"
                    )));
                }
                let u = rng.uniform() * total;
                let mut acc = 0.0;
                let mut pick = nk - 1;
                for (i, &pi) in p[..nk].iter().enumerate() {
                    acc += pi;
                    if u < acc && pi > 0.0 {
                        pick = i;
                        break;
                    }
                }
                // Rounding could leave u >= acc: fall back to the last index with mass.
                if p[pick] == 0.0 {
                    pick = p[..nk].iter().rposition(|&x| x > 0.0).unwrap_or(0);
                }
                *o = pick as u32;
                // Rescale the chosen child to unit norm: only ratios matter at each site,
                // and this keeps long trains away from underflow.
                let s = 1.0 / p[pick].sqrt();
                for b in 0..r1 {
                    phi[b] = prod[pick + nk * b] * s;
                }
            }
        }
        Ok(())
    }
}

/// `n` samples from `Pr(x) ∝ T(x)^2`, row-major (`d` indices each). Right-orthogonalises a
/// copy of `tt` (O(d n r^3)), then O(n d n_k r^2). Use [`Sampler`] to sample repeatedly
/// or conditionally.
pub fn sample(tt: &TensorTrain, n: usize, rng: &mut Rng) -> Result<Vec<u32>> {
    Sampler::new(tt).sample(n, rng)
}
