//! Shared plumbing: embedded font, in-memory rendering, PNG encoding, axis ranges, colours.
//!
//! Every plot renders into an RGB buffer with plotters' `BitMapBackend::with_buffer` and is
//! encoded here with the `png` crate. Encoding ourselves (instead of plotters'
//! `bitmap_encoder`, which pulls in the whole `image` crate) keeps the build small and gives
//! I/O errors that name the path.

use crate::PlotError;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::OnceLock;

/// Family name under which the embedded font is registered with plotters.
pub(crate) const FONT: &str = "sans-serif";

/// DejaVu Sans 2.37 (Bitstream Vera licence, see `assets/DejaVuSans-LICENSE.txt`). Embedded so
/// that rendering needs no system fonts and no fontconfig.
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// Registers the embedded font once per process. O(1) after the first call.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
                .map_err(|_| "embedded DejaVu Sans font could not be parsed".to_string())
        })
        .clone()
        .map_err(PlotError::Drawing)
}

/// Text style in the embedded font.
pub(crate) fn text(size: f64) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

/// Renders `draw` onto a white `size` canvas and writes it to `path` as an 8-bit RGB PNG.
/// Cost: O(width * height) for the buffer and the encoder, plus whatever `draw` does.
pub(crate) fn render<F>(path: &Path, size: (u32, u32), draw: F) -> Result<(), PlotError>
where
    F: FnOnce(&Area) -> Result<(), PlotError>,
{
    ensure_font()?;
    let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    write_png(path, &buf, size)
}

fn write_png(path: &Path, rgb: &[u8], (w, h): (u32, u32)) -> Result<(), PlotError> {
    let io = |e: &dyn std::fmt::Display| PlotError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let file = File::create(path).map_err(|e| io(&e))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    // Plots are mostly flat colour: best compression shrinks them ~2x for a few ms.
    enc.set_compression(png::Compression::Best);
    let mut writer = enc.write_header().map_err(|e| io(&e))?;
    writer.write_image_data(rgb).map_err(|e| io(&e))?;
    writer.finish().map_err(|e| io(&e))
}

/// Tick label for a linear f64 axis: plotters' own format, minus the "-0.0" that rounding
/// residues of tick positions (e.g. -2.8e-17) otherwise print.
pub(crate) fn tick(v: &f64) -> String {
    use plotters::coord::ranged1d::ValueFormatter;
    let s = <plotters::coord::types::RangedCoordf64 as ValueFormatter<f64>>::format(v);
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

/// Min and max of the finite values, `None` when there is none. O(n).
pub(crate) fn finite_range(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Widens `(lo, hi)` by `frac` of its width on each side; a degenerate range gets a width
/// relative to its magnitude so that the axis still has ticks.
pub(crate) fn pad((lo, hi): (f64, f64), frac: f64) -> (f64, f64) {
    let w = hi - lo;
    if w > f64::EPSILON * lo.abs().max(hi.abs()).max(1e-300) {
        (lo - frac * w, hi + frac * w)
    } else {
        let d = (0.1 * lo.abs()).max(0.5);
        (lo - d, hi + d)
    }
}

/// Grows one of the two ranges about its centre so that one data unit spans the same number
/// of pixels on both axes of a `pixels` plotting area (circles stay round, squares square).
pub(crate) fn equal_aspect(
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    (pw, ph): (u32, u32),
) -> ((f64, f64), (f64, f64)) {
    let (pw, ph) = (pw.max(1) as f64, ph.max(1) as f64);
    let s = ((x1 - x0) / pw).max((y1 - y0) / ph);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (
        (cx - s * pw / 2.0, cx + s * pw / 2.0),
        (cy - s * ph / 2.0, cy + s * ph / 2.0),
    )
}

/// Ten distinguishable line colours (matplotlib's "tab10"), cycled by index.
pub(crate) fn palette(i: usize) -> RGBColor {
    const TAB10: [(u8, u8, u8); 10] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ];
    let (r, g, b) = TAB10[i % TAB10.len()];
    RGBColor(r, g, b)
}

/// Viridis colour map at `t` in [0, 1] (clamped), linear between 9 reference colours.
/// Perceptually ordered and readable in greyscale, so value slices read correctly.
pub(crate) fn viridis(t: f64) -> RGBColor {
    const V: [(f64, f64, f64); 9] = [
        (68.0, 1.0, 84.0),
        (71.0, 44.0, 122.0),
        (59.0, 81.0, 139.0),
        (44.0, 113.0, 142.0),
        (33.0, 144.0, 141.0),
        (39.0, 173.0, 129.0),
        (92.0, 200.0, 99.0),
        (170.0, 220.0, 50.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) } * (V.len() - 1) as f64;
    let i = (t.floor() as usize).min(V.len() - 2);
    let f = t - i as f64;
    let mix = |a: f64, b: f64| (a + f * (b - a)).round() as u8;
    let (a, b) = (V[i], V[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Splits a polyline into maximal runs of finite points: a non-finite point (a diverged
/// rollout, a NaN residual) breaks the line instead of being bridged or aborting the plot.
pub(crate) fn finite_runs(points: &[(f64, f64)], keep: impl Fn(f64, f64) -> bool) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![];
    let mut cur = vec![];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() && keep(x, y) {
            cur.push((x, y));
        } else if !cur.is_empty() {
            runs.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs
}

/// Points of a circle as a closed polygon in data coordinates (exact under any aspect).
pub(crate) fn circle_polygon(cx: f64, cy: f64, r: f64, n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            (cx + r * a.cos(), cy + r * a.sin())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_aspect() {
        assert_eq!(
            finite_range([3.0, f64::NAN, -1.0, f64::INFINITY]),
            Some((-1.0, 3.0))
        );
        assert_eq!(finite_range([f64::NAN]), None);
        assert_eq!(pad((0.0, 10.0), 0.1), (-1.0, 11.0));
        let (lo, hi) = pad((2.0, 2.0), 0.1);
        assert!(lo < 2.0 && hi > 2.0);
        // 2 units over 100 px vs 1 unit over 100 px: y must grow to 2 units.
        let (x, y) = equal_aspect((0.0, 2.0), (0.0, 1.0), (100, 100));
        assert_eq!(x, (0.0, 2.0));
        assert_eq!(y, (-0.5, 1.5));
    }

    #[test]
    fn runs_break_at_non_finite() {
        let p = [
            (0.0, 1.0),
            (1.0, f64::NAN),
            (2.0, 3.0),
            (3.0, 4.0),
            (f64::INFINITY, 0.0),
        ];
        let r = finite_runs(&p, |_, _| true);
        assert_eq!(r, vec![vec![(0.0, 1.0)], vec![(2.0, 3.0), (3.0, 4.0)]]);
        let r = finite_runs(&p, |_, y| y > 1.5);
        assert_eq!(r, vec![vec![(2.0, 3.0), (3.0, 4.0)]]);
    }

    #[test]
    fn tick_labels_have_no_negative_zero() {
        assert_eq!(tick(&-2.8e-17), "0.0");
        assert_eq!(tick(&-0.5), "-0.5");
        assert_eq!(tick(&2.0), "2.0");
    }

    #[test]
    fn viridis_ends() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(2.0), viridis(1.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
    }
}
