//! Convergence curves: TT ranks, residuals, errors per iteration.

use crate::canvas::{finite_range, finite_runs, pad, palette, render, text, tick, Area};
use crate::PlotError;
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::prelude::*;
use std::path::Path;

/// Pixel size of [`series`] images.
pub const SERIES_SIZE: (u32, u32) = (900, 600);

/// Lines with at most this many points get a marker on every point (iterations are few).
const MARKER_LIMIT: usize = 60;

type Runs = Vec<Vec<(f64, f64)>>;

/// Writes a [`SERIES_SIZE`] PNG of named lines `(label, points)` against `x_label`, one colour
/// each, with a legend.
///
/// With `log_y` the y axis is logarithmic and points with `y <= 0` are dropped. Non-finite
/// points are dropped too; every dropped point breaks its line (no bridging across a NaN).
/// Fails with [`PlotError::Empty`] if `lines` is empty or no point survives.
/// Cost: O(total points) plus O(width * height) for encoding.
pub fn series(
    path: &Path,
    title: &str,
    x_label: &str,
    lines: &[(&str, Vec<(f64, f64)>)],
    log_y: bool,
) -> Result<(), PlotError> {
    if lines.is_empty() {
        return Err(PlotError::Empty("series got no lines".into()));
    }
    let runs: Vec<Runs> = lines
        .iter()
        .map(|(_, p)| finite_runs(p, |_, y| !log_y || y > 0.0))
        .collect();
    let pts = || runs.iter().flatten().flatten();
    let (Some(xr), Some(yr)) = (finite_range(pts().map(|p| p.0)), finite_range(pts().map(|p| p.1))) else {
        let why = if log_y { "finite, positive" } else { "finite" };
        return Err(PlotError::Empty(format!(
            "no {why} point in {} series lines",
            lines.len()
        )));
    };
    let xr = pad(xr, 0.02);
    let longest = lines.iter().map(|(l, _)| l.chars().count()).max().unwrap_or(0);
    render(path, SERIES_SIZE, |root| {
        if log_y {
            // Pad by a factor, not a difference: 5 % of the decades on each side.
            let (lo, hi) = yr;
            let f = if hi > lo { (hi / lo).powf(0.05) } else { 10.0 };
            let yr = (lo / f, hi * f);
            let corner = legend_corner(
                &runs,
                xr,
                (yr.0.log10(), yr.1.log10()),
                f64::log10,
                longest,
                lines.len(),
            );
            let chart = Chart {
                title,
                x_label,
                lines,
                runs: &runs,
                corner,
            };
            chart.draw(root, xr, (yr.0..yr.1).log_scale(), None)
        } else {
            let yr = pad(yr, 0.05);
            let corner = legend_corner(&runs, xr, yr, |y| y, longest, lines.len());
            let chart = Chart {
                title,
                x_label,
                lines,
                runs: &runs,
                corner,
            };
            chart.draw(root, xr, yr.0..yr.1, Some(&tick))
        }
    })
}

/// The plot corner whose legend box would cover the fewest line samples, so the legend hides
/// as little data as possible. `ty` maps y to the axis' linear scale (identity or log10).
/// Cost: O(total points * 8).
fn legend_corner(
    runs: &[Runs],
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    ty: impl Fn(f64) -> f64,
    longest_label: usize,
    entries: usize,
) -> SeriesLabelPosition {
    // Legend box as a fraction of the plotting area (about 820 x 470 px), from the font size.
    let bw = ((longest_label as f64 * 10.5 + 50.0) / 820.0).min(1.0);
    let bh = ((entries as f64 * 25.0 + 20.0) / 470.0).min(1.0);
    let corners = [
        (SeriesLabelPosition::UpperRight, 1.0 - bw, 1.0 - bh),
        (SeriesLabelPosition::UpperLeft, 0.0, 1.0 - bh),
        (SeriesLabelPosition::LowerRight, 1.0 - bw, 0.0),
        (SeriesLabelPosition::LowerLeft, 0.0, 0.0),
    ];
    let mut hits = [0usize; 4];
    for run in runs.iter().flatten() {
        // Sample along each segment too: a steep line crosses a corner between its points.
        let seg = run
            .windows(2)
            .flat_map(|w| (0..8).map(move |k| (w[0], w[1], k as f64 / 8.0)));
        let pts = seg.map(|(a, b, t)| (a.0 + t * (b.0 - a.0), ty(a.1) + t * (ty(b.1) - ty(a.1))));
        for (x, y) in pts.chain(run.last().map(|p| (p.0, ty(p.1)))) {
            let (u, v) = ((x - x0) / (x1 - x0), (y - y0) / (y1 - y0));
            for (h, &(_, cu, cv)) in hits.iter_mut().zip(&corners) {
                if u >= cu && u <= cu + bw && v >= cv && v <= cv + bh {
                    *h += 1;
                }
            }
        }
    }
    // First minimum wins: upper right unless it is busier than another corner.
    let best = (0..4).min_by_key(|&i| hits[i]).unwrap();
    corners[best].0.clone()
}

/// Everything but the coordinate types, so one `draw` serves linear and log axes.
struct Chart<'a> {
    title: &'a str,
    x_label: &'a str,
    lines: &'a [(&'a str, Vec<(f64, f64)>)],
    runs: &'a [Runs],
    corner: SeriesLabelPosition,
}

impl Chart<'_> {
    /// Draws the chart with a linear or logarithmic y coordinate; `y_fmt` overrides the y tick
    /// labels (the log axis keeps plotters' own).
    fn draw<Y>(
        self,
        root: &Area,
        (x0, x1): (f64, f64),
        y: Y,
        y_fmt: Option<&dyn Fn(&f64) -> String>,
    ) -> Result<(), PlotError>
    where
        Y: AsRangedCoord<Value = f64>,
        Y::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        let Chart {
            title,
            x_label,
            lines,
            runs,
            corner,
        } = self;
        let mut chart = ChartBuilder::on(root)
            .caption(title, text(28.0))
            .margin(16)
            .x_label_area_size(60)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, y)?;
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(x_label)
            .x_label_formatter(&tick)
            .label_style(text(16.0))
            .axis_desc_style(text(20.0))
            .light_line_style(RGBColor(235, 235, 235));
        if let Some(f) = y_fmt {
            mesh.y_label_formatter(f);
        }
        mesh.draw()?;
        for (k, ((label, _), line_runs)) in lines.iter().zip(runs).enumerate() {
            let c = palette(k);
            let mut first = true;
            for run in line_runs {
                let s = chart.draw_series(LineSeries::new(run.iter().copied(), c.stroke_width(2)))?;
                // One legend entry per line, attached to its first drawn run.
                if std::mem::take(&mut first) {
                    s.label(*label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)));
                }
            }
            let n: usize = line_runs.iter().map(Vec::len).sum();
            if n <= MARKER_LIMIT {
                chart.draw_series(line_runs.iter().flatten().map(|&p| Circle::new(p, 3, c.filled())))?;
            }
        }
        chart
            .configure_series_labels()
            .label_font(text(18.0))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(corner)
            .draw()?;
        Ok(())
    }
}
