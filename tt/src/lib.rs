//! # tt: tensor-train numerics for ttpi
//!
//! The numerical core of ttpi. It knows nothing of control, I/O or async: it represents
//! functions of many mixed continuous/discrete variables in the tensor-train (TT) format,
//! builds them from black-box batched evaluations (cross approximation), manipulates them
//! (rounding, algebra, contraction, conditioning, refinement) and queries them (TTGO
//! optimisation, sampling).
//!
//! One file per concept:
//! - [`grid`]: grids per variable (uniform, periodic, discrete) and interpolation stencils.
//! - [`tensor_train`]: the TT format and evaluation at multi-indices.
//! - [`function`]: a TT over grids, evaluated at continuous points; versioned serialization.
//! - [`linalg`]: thin faer wrappers (QR, SVD), sequential by design.
//! - [`ortho`]: left/right orthogonalisation.
//! - [`algebra`]: sums, scaling, shifts, Hadamard products.
//! - [`svd`]: TT-SVD of a small dense tensor.
//! - [`round`]: TT rounding to a relative accuracy and/or a maximum rank.
//! - [`contract`]: inner products, norms (log-scaled), sums and marginals.
//! - [`condition`]: conditioning on a prefix of variables (indices or values, batched).
//! - [`refine`]: moving a TT onto finer grids by interpolating its cores.
//! - [`cross`]: rank-adaptive 2-site cross interpolation (TCI) of a black box.
//! - [`ttgo`]: deterministic beam-search optimisation (TTGO), batched and conditioned.
//! - [`sample`]: exact sampling from a TT distribution.
//! - [`split_eval`]: evaluation through the node tables of the two halves of one split.
//! - [`rng`]: a small reproducible PRNG.
//!
//! Conventions: cores are `(r_{k-1}, n_k, r_k)` column-major; batches of multi-indices are
//! flat row-major `u32` buffers (`d` entries per point); dense tensors are row-major with
//! the last index fastest.

pub mod algebra;
pub mod condition;
pub mod contract;
pub mod cross;
pub mod error;
pub mod function;
pub mod grid;
pub mod linalg;
pub mod ortho;
pub mod refine;
pub mod rng;
pub mod round;
pub mod sample;
pub mod split_eval;
pub mod svd;
pub mod tensor_train;
pub mod ttgo;

pub use error::{Result, TtError};
pub use function::{PrefixCache, SavedTt, TtFunction};
pub use grid::{Grid, Interp};
pub use tensor_train::{Core, TensorTrain};
