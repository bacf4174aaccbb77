//! Rollout paths in a plane, with circular obstacles and a goal.

use crate::canvas::{
    circle_polygon, equal_aspect, finite_range, finite_runs, pad, palette, render, text, tick,
};
use crate::PlotError;
use plotters::prelude::*;
use std::path::Path;

/// Pixel size of [`trajectories`] images.
pub const TRAJECTORIES_SIZE: (u32, u32) = (800, 800);

/// Axis ranges `((x_lo, x_hi), (y_lo, y_hi))`.
pub type Bounds = ((f64, f64), (f64, f64));

/// Checks a user-given axis range: finite and non-empty.
fn check_bounds(b: Bounds) -> Result<Bounds, PlotError> {
    let ((x0, x1), (y0, y1)) = b;
    if ![x0, x1, y0, y1].iter().all(|v| v.is_finite()) {
        return Err(PlotError::NonFinite(format!("bounds {b:?}")));
    }
    if x1 <= x0 || y1 <= y0 {
        return Err(PlotError::Invalid(format!(
            "bounds {b:?} must satisfy lo < hi on both axes"
        )));
    }
    Ok(b)
}

/// Writes a [`TRAJECTORIES_SIZE`] PNG of `paths` (one colour each, hollow circle at the
/// start, filled dot at the end), grey filled `circles` `(cx, cy, r)`, and a red cross at
/// `goal`.
///
/// Axis ranges are `bounds` `((x_lo, x_hi), (y_lo, y_hi))` when given, else the extent of all
/// drawn things plus 5 %. When `circles` is non-empty the plane is spatial, so the ranges are
/// widened to equal aspect (obstacles look round); otherwise they fill the frame (phase
/// portraits with unrelated units). Non-finite path points are dropped and break the line;
/// non-finite or non-positive obstacle data, goal or bounds are errors. Fails with
/// [`PlotError::Empty`] if no path has a finite point.
/// Cost: O(total path points + 64 * circles) plus O(width * height) for encoding.
#[allow(clippy::too_many_arguments)] // The signature is the crate's fixed, plain-data API.
pub fn trajectories(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    paths: &[Vec<(f64, f64)>],
    circles: &[(f64, f64, f64)],
    goal: Option<(f64, f64)>,
    bounds: Option<Bounds>,
) -> Result<(), PlotError> {
    for (k, &(cx, cy, r)) in circles.iter().enumerate() {
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            return Err(PlotError::NonFinite(format!("circle {k} = ({cx}, {cy}, {r})")));
        }
        if r <= 0.0 {
            return Err(PlotError::Invalid(format!("circle {k} has radius {r} <= 0")));
        }
    }
    if let Some((gx, gy)) = goal {
        if !(gx.is_finite() && gy.is_finite()) {
            return Err(PlotError::NonFinite(format!("goal ({gx}, {gy})")));
        }
    }
    let bounds = bounds.map(check_bounds).transpose()?;
    let runs: Vec<Vec<Vec<(f64, f64)>>> = paths.iter().map(|p| finite_runs(p, |_, _| true)).collect();
    if runs.iter().all(|r| r.is_empty()) {
        return Err(PlotError::Empty(format!(
            "none of the {} trajectories has a finite point",
            paths.len()
        )));
    }

    let (xr, yr) = match bounds {
        Some(b) => b,
        None => {
            let pts = runs.iter().flatten().flatten().copied();
            let xs = pts
                .clone()
                .map(|p| p.0)
                .chain(circles.iter().flat_map(|c| [c.0 - c.2, c.0 + c.2]));
            let ys = pts
                .map(|p| p.1)
                .chain(circles.iter().flat_map(|c| [c.1 - c.2, c.1 + c.2]));
            let (xs, ys) = (xs.chain(goal.map(|g| g.0)), ys.chain(goal.map(|g| g.1)));
            // Non-empty: at least one finite path point exists.
            (
                pad(finite_range(xs).unwrap(), 0.05),
                pad(finite_range(ys).unwrap(), 0.05),
            )
        }
    };

    render(path, TRAJECTORIES_SIZE, |root| {
        let mut builder = ChartBuilder::on(root);
        builder
            .caption(title, text(28.0))
            .margin(16)
            .x_label_area_size(60)
            .y_label_area_size(80);
        let (xr, yr) = if circles.is_empty() {
            (xr, yr)
        } else {
            // The plotting area's pixel size is only known once a chart exists.
            let probe = builder.build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
            equal_aspect(xr, yr, probe.plotting_area().dim_in_pixel())
        };
        let mut chart = builder.build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .label_style(text(16.0))
            .axis_desc_style(text(20.0))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;

        let obstacle = RGBColor(150, 150, 150);
        for &(cx, cy, r) in circles {
            let poly = circle_polygon(cx, cy, r, 96);
            chart.draw_series(std::iter::once(Polygon::new(
                poly.clone(),
                obstacle.mix(0.6).filled(),
            )))?;
            let mut ring = poly;
            ring.push(ring[0]);
            chart.draw_series(std::iter::once(PathElement::new(ring, BLACK.stroke_width(1))))?;
        }
        // Many rollouts overlap: thinner lines keep them apart.
        let width = if paths.len() > 10 { 1 } else { 2 };
        for (k, path_runs) in runs.iter().enumerate() {
            let c = palette(k);
            for run in path_runs {
                chart.draw_series(std::iter::once(PathElement::new(
                    run.clone(),
                    c.stroke_width(width),
                )))?;
            }
            if let (Some(first), Some(last)) = (path_runs.first(), path_runs.last()) {
                chart.draw_series(std::iter::once(Circle::new(first[0], 5, c.stroke_width(2))))?;
                chart.draw_series(std::iter::once(Circle::new(*last.last().unwrap(), 4, c.filled())))?;
            }
        }
        if let Some(g) = goal {
            chart.draw_series(std::iter::once(Cross::new(g, 9, RED.stroke_width(3))))?;
        }
        Ok(())
    })
}
