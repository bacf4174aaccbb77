//! The one error type of the crate: every failure a caller can act on, in one line.

use std::fmt;

/// Errors from tensor-train operations. Each variant's message names the problem.
#[derive(Clone, Debug, PartialEq)]
pub enum TtError {
    /// A shape, size or rank does not fit (e.g. cores whose ranks do not chain).
    Shape(String),
    /// A parameter is out of its valid range (a grid with n < 2, a negative tolerance, ...).
    InvalidArgument(String),
    /// A black-box function returned NaN or infinity.
    NonFinite(String),
    /// A black-box function is identically zero on every index tried.
    ZeroFunction,
    /// A black-box function reported its own failure.
    Function(String),
    /// A dense linear-algebra kernel failed (e.g. an SVD did not converge).
    LinearAlgebra(String),
    /// A serialized object has an unknown format or version.
    Format(String),
}

impl fmt::Display for TtError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TtError::Shape(m) => write!(f, "shape mismatch: {m}"),
            TtError::InvalidArgument(m) => write!(f, "invalid argument: {m}"),
            TtError::NonFinite(m) => write!(f, "function returned a non-finite value: {m}"),
            TtError::ZeroFunction => write!(
                f,
                "function is identically zero on every index sampled; nothing to approximate"
            ),
            TtError::Function(m) => write!(f, "function evaluation failed: {m}"),
            TtError::LinearAlgebra(m) => write!(f, "linear algebra failed: {m}"),
            TtError::Format(m) => write!(f, "bad serialized tensor train: {m}"),
        }
    }
}

impl std::error::Error for TtError {}

/// Result alias used across the crate.
pub type Result<T> = std::result::Result<T, TtError>;

/// Returns `Err(TtError::Shape)` with the formatted message unless `cond` holds.
macro_rules! ensure_shape {
    ($cond:expr, $($arg:tt)*) => {
        if !$cond {
            return Err($crate::error::TtError::Shape(format!($($arg)*)));
        }
    };
}
/// Returns `Err(TtError::InvalidArgument)` with the formatted message unless `cond` holds.
macro_rules! ensure_arg {
    ($cond:expr, $($arg:tt)*) => {
        if !$cond {
            return Err($crate::error::TtError::InvalidArgument(format!($($arg)*)));
        }
    };
}
pub(crate) use ensure_arg;
pub(crate) use ensure_shape;
