//! Value-function slices: a coloured grid with a colour bar.

use crate::canvas::{finite_range, pad, render, text, tick, viridis};
use crate::PlotError;
use plotters::prelude::*;
use std::path::Path;

/// Pixel size of [`heatmap`] images.
pub const HEATMAP_SIZE: (u32, u32) = (900, 700);

/// Colour of cells whose value is NaN or infinite (they are drawn, not dropped, so that a hole
/// in a value function is visible rather than silently interpolated).
const MISSING: RGBColor = RGBColor(190, 190, 190);

/// Cell boundaries around strictly increasing nodes: midpoints inside, half a spacing
/// outside, so each cell is centred on its node even on non-uniform grids.
fn edges(name: &str, nodes: &[f64]) -> Result<Vec<f64>, PlotError> {
    if nodes.is_empty() {
        return Err(PlotError::Empty(format!("heatmap {name} has no nodes")));
    }
    if let Some(i) = nodes.iter().position(|v| !v.is_finite()) {
        return Err(PlotError::NonFinite(format!(
            "heatmap {name}[{i}] = {}",
            nodes[i]
        )));
    }
    if let Some(i) = nodes.windows(2).position(|w| w[1] <= w[0]) {
        return Err(PlotError::Invalid(format!(
            "heatmap {name} must be strictly increasing, but {name}[{}] = {} >= {name}[{}] = {}",
            i,
            nodes[i],
            i + 1,
            nodes[i + 1]
        )));
    }
    let n = nodes.len();
    if n == 1 {
        return Ok(vec![nodes[0] - 0.5, nodes[0] + 0.5]);
    }
    let mut e = Vec::with_capacity(n + 1);
    e.push(nodes[0] - (nodes[1] - nodes[0]) / 2.0);
    e.extend(nodes.windows(2).map(|w| (w[0] + w[1]) / 2.0));
    e.push(nodes[n - 1] + (nodes[n - 1] - nodes[n - 2]) / 2.0);
    Ok(e)
}

/// Writes a [`HEATMAP_SIZE`] PNG of `values` on the grid `xs` x `ys`, with a viridis colour
/// bar labelled with the value range.
///
/// `values` is row-major with one row per y node: `values[j * xs.len() + i]` is the value at
/// `(xs[i], ys[j])`. Nodes must be finite and strictly increasing (any spacing); each value
/// fills the cell around its node. Non-finite values are drawn grey and excluded from the
/// colour scale; if no value is finite the call fails with [`PlotError::NonFinite`].
/// Cost: O(xs.len() * ys.len()) rectangles plus O(width * height) for encoding.
pub fn heatmap(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    xs: &[f64],
    ys: &[f64],
    values: &[f64],
) -> Result<(), PlotError> {
    let (xe, ye) = (edges("xs", xs)?, edges("ys", ys)?);
    if values.len() != xs.len() * ys.len() {
        return Err(PlotError::Shape(format!(
            "heatmap values has {} entries, expected ys.len() * xs.len() = {} * {} = {}",
            values.len(),
            ys.len(),
            xs.len(),
            xs.len() * ys.len()
        )));
    }
    let (vmin, vmax) = finite_range(values.iter().copied()).ok_or_else(|| {
        PlotError::NonFinite(format!("all {} heatmap values are NaN or infinite", values.len()))
    })?;
    // A constant slice still gets a scale (centred on the value) rather than a division by 0.
    let (vmin, vmax) = if vmax > vmin {
        (vmin, vmax)
    } else {
        pad((vmin, vmax), 0.0)
    };
    let colour = |v: f64| {
        if v.is_finite() {
            viridis((v - vmin) / (vmax - vmin))
        } else {
            MISSING
        }
    };

    render(path, HEATMAP_SIZE, |root| {
        let body = root.titled(title, text(28.0))?;
        let (main, bar) = body.split_horizontally(body.dim_in_pixel().0 - 130);
        // Same bottom label height on both charts keeps the colour bar aligned with the map.
        let bottom = 60;

        let mut chart = ChartBuilder::on(&main)
            .margin(12)
            .x_label_area_size(bottom)
            .y_label_area_size(80)
            .build_cartesian_2d(xe[0]..xe[xs.len()], ye[0]..ye[ys.len()])?;
        chart.draw_series(ys.iter().enumerate().flat_map(|(j, _)| {
            let (xe, ye) = (&xe, &ye);
            (0..xs.len()).map(move |i| {
                let c = colour(values[j * xs.len() + i]);
                Rectangle::new([(xe[i], ye[j]), (xe[i + 1], ye[j + 1])], c.filled())
            })
        }))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .label_style(text(16.0))
            .axis_desc_style(text(20.0))
            .draw()?;

        let mut scale = ChartBuilder::on(&bar)
            .margin_top(12)
            .margin_bottom(12)
            .margin_right(8)
            .x_label_area_size(bottom)
            .right_y_label_area_size(80)
            .build_cartesian_2d(0.0..1.0, vmin..vmax)?;
        const STEPS: usize = 128;
        let dv = (vmax - vmin) / STEPS as f64;
        scale.draw_series((0..STEPS).map(|k| {
            let v0 = vmin + k as f64 * dv;
            Rectangle::new([(0.0, v0), (1.0, v0 + dv)], colour(v0 + dv / 2.0).filled())
        }))?;
        scale
            .configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_labels(8)
            .y_label_formatter(&tick)
            .label_style(text(16.0))
            .draw()?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_centre_cells_on_nodes() {
        assert_eq!(edges("xs", &[0.0, 1.0, 3.0]).unwrap(), vec![-0.5, 0.5, 2.0, 4.0]);
        assert_eq!(edges("xs", &[2.0]).unwrap(), vec![1.5, 2.5]);
        assert!(matches!(edges("xs", &[]), Err(PlotError::Empty(_))));
        assert!(matches!(edges("xs", &[0.0, 0.0]), Err(PlotError::Invalid(_))));
        assert!(matches!(
            edges("ys", &[0.0, f64::NAN]),
            Err(PlotError::NonFinite(_))
        ));
    }
}
