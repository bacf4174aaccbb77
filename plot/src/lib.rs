//! PNG plots for TTPI results: plain numbers in, a PNG file out, no knowledge of tensor trains.
//!
//! * [`heatmap`]: a 2-D slice of a value function with a colour bar.
//! * [`trajectories`]: rollout paths with circular obstacles and a goal.
//! * [`series`]: ranks, residuals or errors per iteration, optionally on a log axis.
//! * [`poses`]: a square slider's outlines along a pushing trajectory.
//!
//! Rendering uses plotters' bitmap backend with an embedded DejaVu Sans font, so it works on
//! machines without any installed font or fontconfig. Image sizes are fixed per plot kind
//! ([`HEATMAP_SIZE`], ...). Non-finite data points are dropped where a plot can do without
//! them (path and series points, poses; they break lines) and reported as
//! [`PlotError::NonFinite`] where they cannot (axis nodes, obstacles, goals, bounds); each
//! function documents its rule.

mod canvas;
mod error;
mod heatmap;
mod poses;
mod series;
mod trajectories;

pub use error::PlotError;
pub use heatmap::{heatmap, HEATMAP_SIZE};
pub use poses::{poses, POSES_SIZE};
pub use series::{series, SERIES_SIZE};
pub use trajectories::{trajectories, Bounds, TRAJECTORIES_SIZE};
