//! The single error type of the crate.

use std::fmt;
use std::path::PathBuf;

/// Why a plot could not be written. `Display` is always one line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PlotError {
    /// Creating or writing the PNG file failed (missing directory, permissions, full disk).
    Io { path: PathBuf, message: String },
    /// plotters reported a failure while rasterising (font, coordinates, backend).
    Drawing(String),
    /// Slice lengths that do not fit together, e.g. `values.len() != xs.len() * ys.len()`.
    Shape(String),
    /// Nothing drawable was given (no lines, no points, or every point was dropped).
    Empty(String),
    /// A non-finite number where it cannot be dropped (axis nodes, obstacle, goal, bounds).
    NonFinite(String),
    /// A finite but meaningless argument (non-increasing axis nodes, radius <= 0, empty bounds).
    Invalid(String),
}

impl fmt::Display for PlotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Messages from plotters or the OS may span lines; the contract is one line.
        let one_line = |s: &str| s.split_whitespace().collect::<Vec<_>>().join(" ");
        match self {
            PlotError::Io { path, message } => {
                write!(f, "cannot write PNG {}: {}", path.display(), one_line(message))
            }
            PlotError::Drawing(m) => write!(f, "plot drawing failed: {}", one_line(m)),
            PlotError::Shape(m) => write!(f, "bad plot input shape: {}", one_line(m)),
            PlotError::Empty(m) => write!(f, "nothing to plot: {}", one_line(m)),
            PlotError::NonFinite(m) => write!(f, "non-finite plot input: {}", one_line(m)),
            PlotError::Invalid(m) => write!(f, "invalid plot input: {}", one_line(m)),
        }
    }
}

impl std::error::Error for PlotError {}

impl<E: std::error::Error + Send + Sync> From<plotters::drawing::DrawingAreaErrorKind<E>> for PlotError {
    fn from(e: plotters::drawing::DrawingAreaErrorKind<E>) -> Self {
        PlotError::Drawing(e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_is_one_line() {
        let e = PlotError::Io {
            path: "/x/y.png".into(),
            message: "line one\nline two".into(),
        };
        let s = e.to_string();
        assert!(!s.contains('\n'), "{s}");
        assert_eq!(s, "cannot write PNG /x/y.png: line one line two");
        assert_eq!(
            PlotError::Empty("no lines".into()).to_string(),
            "nothing to plot: no lines"
        );
    }
}
