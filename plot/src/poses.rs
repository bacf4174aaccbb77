//! Planar pushing: outlines of a square slider along a trajectory.

use crate::canvas::{equal_aspect, finite_range, pad, render, text, tick};
use crate::PlotError;
use plotters::prelude::*;
use std::path::Path;

/// Pixel size of [`poses`] images.
pub const POSES_SIZE: (u32, u32) = (800, 800);

/// At most this many outlines are drawn; the centre path always uses every pose.
const MAX_OUTLINES: usize = 30;

/// Indices of the poses to outline: the first, then each pose that moved at least one slider
/// width or turned at least 22.5 degrees since the last outlined one, and the last, thinned
/// evenly to [`MAX_OUTLINES`]. Dense outlines of a slow push would merge into a blot.
/// Cost: O(poses).
fn outline_indices(p: &[(f64, f64, f64)], h: f64) -> Vec<usize> {
    let mut keep = vec![0];
    for (i, q) in p.iter().enumerate().skip(1) {
        let r = &p[*keep.last().unwrap()];
        if (q.0 - r.0).hypot(q.1 - r.1) >= 2.0 * h || (q.2 - r.2).abs() >= std::f64::consts::PI / 8.0 {
            keep.push(i);
        }
    }
    if *keep.last().unwrap() != p.len() - 1 {
        keep.push(p.len() - 1);
    }
    if keep.len() > MAX_OUTLINES {
        let n = keep.len();
        keep = (0..MAX_OUTLINES)
            .map(|k| keep[k * (n - 1) / (MAX_OUTLINES - 1)])
            .collect();
    }
    keep
}

/// Corners of a square of half-width `h` at pose `(x, y, theta)`, closed (5 points), plus the
/// midpoint of the face the body x axis points to, which shows the heading (a square alone is
/// symmetric under quarter turns).
fn square(&(x, y, th): &(f64, f64, f64), h: f64) -> (Vec<(f64, f64)>, (f64, f64)) {
    let (s, c) = th.sin_cos();
    let at = |u: f64, v: f64| (x + c * u - s * v, y + s * u + c * v);
    let ring = vec![at(h, h), at(-h, h), at(-h, -h), at(h, -h), at(h, h)];
    (ring, at(h, 0.0))
}

/// Writes a [`POSES_SIZE`] PNG of the square slider (half-width `half_width`) at each
/// `(x, y, theta)` pose, coloured from light (start) to dark (end) blue, with a heading tick
/// from the centre to the front face, the path of centres, and the goal pose in red.
///
/// Axes are equal-aspect and cover every drawn square plus 5 %. Poses with a non-finite
/// component are dropped; a non-finite goal or a `half_width` that is not finite and
/// positive is an error; [`PlotError::Empty`] if no pose is finite.
/// Cost: O(poses) plus O(width * height) for encoding.
pub fn poses(
    path: &Path,
    title: &str,
    poses: &[(f64, f64, f64)],
    half_width: f64,
    goal: Option<(f64, f64, f64)>,
) -> Result<(), PlotError> {
    if !half_width.is_finite() || half_width <= 0.0 {
        return Err(PlotError::Invalid(format!(
            "slider half_width {half_width} must be finite and > 0"
        )));
    }
    if let Some(g) = goal {
        if !(g.0.is_finite() && g.1.is_finite() && g.2.is_finite()) {
            return Err(PlotError::NonFinite(format!("goal pose {g:?}")));
        }
    }
    let kept: Vec<(f64, f64, f64)> = poses
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
        .collect();
    if kept.is_empty() {
        return Err(PlotError::Empty(format!(
            "none of the {} poses is finite",
            poses.len()
        )));
    }
    // A rotated square stays within sqrt(2) h of its centre.
    let reach = half_width * std::f64::consts::SQRT_2;
    let centres = kept.iter().chain(goal.iter());
    let xr = finite_range(centres.clone().flat_map(|p| [p.0 - reach, p.0 + reach])).unwrap();
    let yr = finite_range(centres.flat_map(|p| [p.1 - reach, p.1 + reach])).unwrap();
    let (xr, yr) = (pad(xr, 0.05), pad(yr, 0.05));

    render(path, POSES_SIZE, |root| {
        let mut builder = ChartBuilder::on(root);
        builder
            .caption(title, text(28.0))
            .margin(16)
            .x_label_area_size(60)
            .y_label_area_size(80);
        let probe = builder.build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
        let (xr, yr) = equal_aspect(xr, yr, probe.plotting_area().dim_in_pixel());
        let mut chart = builder.build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
        chart
            .configure_mesh()
            .x_desc("x")
            .y_desc("y")
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .label_style(text(16.0))
            .axis_desc_style(text(20.0))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;

        let n = kept.len();
        let blue = |t: f64| {
            let m = |a: f64, b: f64| (a + t * (b - a)).round() as u8;
            RGBColor(m(150.0, 8.0), m(190.0, 48.0), m(240.0, 107.0))
        };
        for i in outline_indices(&kept, half_width) {
            let c = blue(if n == 1 { 1.0 } else { i as f64 / (n - 1) as f64 });
            let (ring, front) = square(&kept[i], half_width);
            let centre = (kept[i].0, kept[i].1);
            chart.draw_series(std::iter::once(PathElement::new(ring, c.stroke_width(2))))?;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![centre, front],
                c.stroke_width(2),
            )))?;
        }
        let path: Vec<(f64, f64)> = kept.iter().map(|p| (p.0, p.1)).collect();
        chart.draw_series(std::iter::once(PathElement::new(path, BLACK.stroke_width(1))))?;
        chart.draw_series(std::iter::once(Circle::new(
            (kept[0].0, kept[0].1),
            4,
            BLACK.filled(),
        )))?;
        if let Some(g) = goal {
            let (ring, front) = square(&g, half_width);
            chart.draw_series(std::iter::once(PathElement::new(ring, RED.stroke_width(3))))?;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(g.0, g.1), front],
                RED.stroke_width(3),
            )))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outlines_skip_overlapping_poses() {
        let line: Vec<(f64, f64, f64)> = (0..101).map(|i| (i as f64 * 0.01, 0.0, 0.0)).collect();
        // 2h just under 0.1: one outline per 0.1 of travel, first and last included.
        assert_eq!(
            outline_indices(&line, 0.0499),
            (0..=10).map(|k| 10 * k).collect::<Vec<_>>()
        );
        let spin: Vec<(f64, f64, f64)> = (0..9).map(|i| (0.0, 0.0, i as f64 * 0.2)).collect();
        assert_eq!(outline_indices(&spin, 1.0), vec![0, 2, 4, 6, 8]);
        let long: Vec<(f64, f64, f64)> = (0..1000).map(|i| (i as f64, 0.0, 0.0)).collect();
        let k = outline_indices(&long, 0.1);
        assert_eq!((k.len(), k[0], k[k.len() - 1]), (MAX_OUTLINES, 0, 999));
    }

    #[test]
    fn square_corners_rotate_about_centre() {
        let (ring, front) = square(&(1.0, 2.0, std::f64::consts::FRAC_PI_2), 0.5);
        let want = [(0.5, 2.5), (0.5, 1.5), (1.5, 1.5), (1.5, 2.5), (0.5, 2.5)];
        for (p, q) in ring.iter().zip(want) {
            assert!(
                (p.0 - q.0).abs() < 1e-12 && (p.1 - q.1).abs() < 1e-12,
                "{p:?} vs {q:?}"
            );
        }
        assert!((front.0 - 1.0).abs() < 1e-12 && (front.1 - 2.5).abs() < 1e-12);
    }
}
