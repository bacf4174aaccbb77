//! Size bounds that a decoder enforces before it allocates anything.

/// Hard ceiling on a bincode header, whatever [`Limits::max_header`] says. While decoding
/// a header of `H` bytes bincode may reserve at most about `16 * H` bytes (at least
/// 1 KiB), whatever lengths it declares.
pub const HEADER_HARD_LIMIT: usize = 1 << 20;

/// Bounds checked by every decoder (and by the encoders, so that what this crate sends
/// it would also accept). Defaults fit the largest batches TTPI sends with a wide margin.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Whole frame or model blob, bytes. Default 64 MiB.
    pub max_payload: usize,
    /// Bincode header of one frame or blob, bytes; capped at [`HEADER_HARD_LIMIT`]. Default 64 KiB.
    pub max_header: usize,
    /// Rows of any array (points, states, values). Default 16 Mi (2^24).
    pub max_points: usize,
    /// Columns of any array, and variables of a model. Default 256.
    pub max_dim: usize,
    /// Any string (id, system name, parameter key or value, error message), bytes. Default 4 KiB.
    pub max_string: usize,
    /// Entries of any list (parameters, model references, missing models). Default 256.
    pub max_items: usize,
    /// Accept NaN and infinities in f64 arrays and models. Default false: kernels are
    /// meaningless on them, so a non-finite number is reported where it enters.
    pub allow_non_finite: bool,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_payload: 64 << 20,
            max_header: 64 << 10,
            max_points: 1 << 24,
            max_dim: 256,
            max_string: 4 << 10,
            max_items: 256,
            allow_non_finite: false,
        }
    }
}

impl Limits {
    /// The header bound actually in force: `min(max_header, HEADER_HARD_LIMIT)`.
    pub fn header_bound(&self) -> usize {
        self.max_header.min(HEADER_HARD_LIMIT)
    }
}
