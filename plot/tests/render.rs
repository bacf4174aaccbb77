//! End-to-end: every plot writes a real PNG of the advertised size, with visible content and
//! text, and every documented input error is reported instead of panicking.

use plot::{heatmap, poses, series, trajectories, PlotError};
use plot::{HEATMAP_SIZE, POSES_SIZE, SERIES_SIZE, TRAJECTORIES_SIZE};
use std::path::PathBuf;

/// A fresh file path under the system temp dir, unique per process and test.
fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("plot-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(format!("{name}.png"));
    let _ = std::fs::remove_file(&p);
    p
}

/// Decoded 8-bit RGB image.
struct Rgb {
    w: u32,
    h: u32,
    px: Vec<u8>,
}

impl Rgb {
    fn at(&self, x: u32, y: u32) -> (u8, u8, u8) {
        let i = 3 * (y * self.w + x) as usize;
        (self.px[i], self.px[i + 1], self.px[i + 2])
    }
    /// Pixels in rows `y0..y1` that are not white.
    fn ink(&self, y0: u32, y1: u32) -> usize {
        (y0..y1)
            .flat_map(|y| (0..self.w).map(move |x| (x, y)))
            .filter(|&(x, y)| self.at(x, y) != (255, 255, 255))
            .count()
    }
    fn count(&self, pred: impl Fn((u8, u8, u8)) -> bool) -> usize {
        self.px.chunks(3).filter(|c| pred((c[0], c[1], c[2]))).count()
    }
}

/// Checks the PNG signature and IHDR size by hand, then decodes and returns the pixels.
fn load(path: &PathBuf, size: (u32, u32)) -> Rgb {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((w, h), size, "IHDR size");
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut px = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut px).unwrap();
    assert_eq!(
        (info.color_type, info.bit_depth),
        (png::ColorType::Rgb, png::BitDepth::Eight)
    );
    assert_eq!((info.width, info.height), size);
    px.truncate(info.buffer_size());
    Rgb { w, h, px }
}

fn grid(n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n)
        .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
        .collect()
}

#[test]
fn heatmap_draws_colour_scale_and_text() {
    let (xs, ys) = (grid(30, -1.0, 1.0), grid(20, 0.0, 2.0));
    let values: Vec<f64> = ys
        .iter()
        .flat_map(|&y| xs.iter().map(move |&x| x * x + y))
        .collect();
    let p = tmp("heatmap");
    heatmap(&p, "V(x, y)", "x", "y", &xs, &ys, &values).unwrap();
    let img = load(&p, HEATMAP_SIZE);
    // Both ends of viridis appear: the minimum (dark purple) and the maximum (yellow).
    let near = |c: (u8, u8, u8), r: (u8, u8, u8)| {
        (c.0 as i32 - r.0 as i32).abs() + (c.1 as i32 - r.1 as i32).abs() + (c.2 as i32 - r.2 as i32).abs()
            < 30
    };
    assert!(
        img.count(|c| near(c, (68, 1, 84))) > 500,
        "no dark end of the colour map"
    );
    assert!(
        img.count(|c| near(c, (253, 231, 37))) > 500,
        "no bright end of the colour map"
    );
    // Title text sits in the top band.
    assert!(img.ink(0, 40) > 100, "title not rendered");
}

#[test]
fn heatmap_non_finite_cells_are_grey_not_fatal() {
    let (xs, ys) = (grid(4, 0.0, 1.0), grid(3, 0.0, 1.0));
    let mut values: Vec<f64> = (0..12).map(f64::from).collect();
    values[5] = f64::NAN;
    values[6] = f64::INFINITY;
    let p = tmp("heatmap-nan");
    heatmap(&p, "holes", "x", "y", &xs, &ys, &values).unwrap();
    let img = load(&p, HEATMAP_SIZE);
    assert!(
        img.count(|c| c == (190, 190, 190)) > 1000,
        "missing cells not drawn grey"
    );
}

#[test]
fn heatmap_input_errors() {
    let p = tmp("heatmap-bad");
    let xs = [0.0, 1.0, 2.0];
    let ys = [0.0, 1.0];
    let r = heatmap(&p, "t", "x", "y", &xs, &ys, &[0.0; 5]);
    assert!(matches!(r, Err(PlotError::Shape(_))), "{r:?}");
    let r = heatmap(&p, "t", "x", "y", &xs, &[], &[]);
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
    let r = heatmap(&p, "t", "x", "y", &[0.0, 2.0, 1.0], &ys, &[0.0; 6]);
    assert!(matches!(r, Err(PlotError::Invalid(_))), "{r:?}");
    let r = heatmap(&p, "t", "x", "y", &xs, &ys, &[f64::NAN; 6]);
    assert!(matches!(r, Err(PlotError::NonFinite(_))), "{r:?}");
    assert!(!p.exists(), "no file on error");
    // Constant values are legal (a flat value function early on).
    heatmap(&p, "flat", "x", "y", &xs, &ys, &[3.0; 6]).unwrap();
    load(&p, HEATMAP_SIZE);
}

#[test]
fn trajectories_draw_paths_obstacles_goal() {
    let paths: Vec<Vec<(f64, f64)>> = (0..3)
        .map(|k| {
            (0..50)
                .map(|i| (i as f64 / 49.0, (k as f64 - 1.0) * 0.3 * (i as f64 / 8.0).sin()))
                .collect()
        })
        .collect();
    let p = tmp("traj");
    trajectories(
        &p,
        "rollouts",
        "x",
        "y",
        &paths,
        &[(0.5, 0.0, 0.1)],
        Some((1.0, 0.0)),
        None,
    )
    .unwrap();
    let img = load(&p, TRAJECTORIES_SIZE);
    // First palette colour (path 0), the goal's red, and the obstacle grey are all present.
    assert!(img.count(|c| c == (31, 119, 180)) > 50, "path 0 colour missing");
    assert!(img.count(|c| c == (255, 0, 0)) > 20, "goal cross missing");
    assert!(
        img.count(|c| c.0 == c.1 && c.1 == c.2 && c.0 > 170 && c.0 < 200) > 500,
        "obstacle missing"
    );
    assert!(img.ink(0, 40) > 100, "title not rendered");
}

#[test]
fn trajectories_drop_non_finite_points_and_report_bad_geometry() {
    let p = tmp("traj-bad");
    let path = vec![(0.0, 0.0), (f64::NAN, 1.0), (1.0, 1.0), (2.0, 0.5)];
    trajectories(
        &p,
        "t",
        "x",
        "y",
        &[path],
        &[],
        None,
        Some(((-1.0, 3.0), (-1.0, 2.0))),
    )
    .unwrap();
    load(&p, TRAJECTORIES_SIZE);
    let nan = vec![vec![(f64::NAN, 0.0)]];
    let r = trajectories(&p, "t", "x", "y", &nan, &[], None, None);
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
    let ok = vec![vec![(0.0, 0.0), (1.0, 1.0)]];
    let r = trajectories(&p, "t", "x", "y", &ok, &[(0.0, 0.0, -1.0)], None, None);
    assert!(matches!(r, Err(PlotError::Invalid(_))), "{r:?}");
    let r = trajectories(&p, "t", "x", "y", &ok, &[], Some((f64::NAN, 0.0)), None);
    assert!(matches!(r, Err(PlotError::NonFinite(_))), "{r:?}");
    let r = trajectories(&p, "t", "x", "y", &ok, &[], None, Some(((1.0, 0.0), (0.0, 1.0))));
    assert!(matches!(r, Err(PlotError::Invalid(_))), "{r:?}");
}

#[test]
fn series_linear_and_log() {
    let ranks: Vec<(f64, f64)> = (0..12).map(|i| (i as f64, (2 + i.min(6)) as f64)).collect();
    let resid: Vec<(f64, f64)> = (0..12).map(|i| (i as f64, 10f64.powi(-i))).collect();
    let p = tmp("series-lin");
    series(&p, "ranks", "iteration", &[("max rank", ranks.clone())], false).unwrap();
    let img = load(&p, SERIES_SIZE);
    assert!(img.count(|c| c == (31, 119, 180)) > 100, "line colour missing");
    let p = tmp("series-log");
    // Zero and NaN are dropped on the log axis, not fatal.
    let mut r2 = resid.clone();
    r2[3].1 = 0.0;
    r2[4].1 = f64::NAN;
    series(
        &p,
        "residual",
        "iteration",
        &[("residual", r2), ("rank", ranks)],
        true,
    )
    .unwrap();
    let img = load(&p, SERIES_SIZE);
    assert!(img.count(|c| c == (31, 119, 180)) > 100, "first line missing");
    assert!(img.count(|c| c == (255, 127, 14)) > 100, "second line missing");
}

#[test]
fn series_text_depends_on_title() {
    // Same data, different titles: the difference must be confined to the title band, which
    // proves the embedded font rasterises glyphs (not boxes, not nothing).
    let line = vec![(0.0, 1.0), (1.0, 2.0)];
    let (a, b) = (tmp("title-a"), tmp("title-b"));
    series(&a, "", "iteration", &[("l", line.clone())], false).unwrap();
    series(&b, "Residual WWW", "iteration", &[("l", line)], false).unwrap();
    let (ia, ib) = (load(&a, SERIES_SIZE), load(&b, SERIES_SIZE));
    let diff: Vec<u32> = (0..ia.h)
        .filter(|&y| (0..ia.w).any(|x| ia.at(x, y) != ib.at(x, y)))
        .collect();
    assert!(!diff.is_empty(), "title did not change the image");
    assert_eq!(ia.ink(0, 8), 0);
    assert!(ib.ink(0, 50) > 200, "title ink {}", ib.ink(0, 50));
}

#[test]
fn series_errors() {
    let p = tmp("series-bad");
    let r = series(&p, "t", "x", &[], false);
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
    let r = series(&p, "t", "x", &[("neg", vec![(0.0, -1.0), (1.0, 0.0)])], true);
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
}

#[test]
fn poses_draw_slider_and_goal() {
    let traj: Vec<(f64, f64, f64)> = (0..100)
        .map(|i| (i as f64 * 0.01, 0.2 * (i as f64 * 0.05).sin(), i as f64 * 0.02))
        .collect();
    let p = tmp("poses");
    poses(&p, "pushing", &traj, 0.05, Some((1.0, 0.0, 0.0))).unwrap();
    let img = load(&p, POSES_SIZE);
    assert!(img.count(|c| c == (255, 0, 0)) > 100, "goal outline missing");
    assert!(
        img.count(|c| c.2 > 100 && c.0 < 160 && c.2 > c.0 + 60) > 500,
        "slider outlines missing"
    );
    let r = poses(&p, "t", &traj, 0.0, None);
    assert!(matches!(r, Err(PlotError::Invalid(_))), "{r:?}");
    let r = poses(&p, "t", &[(f64::NAN, 0.0, 0.0)], 0.1, None);
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
}

#[test]
fn io_error_names_the_path() {
    let p = std::env::temp_dir()
        .join("plot-tests-no-such-dir-8d1f")
        .join("x.png");
    let r = series(&p, "t", "x", &[("l", vec![(0.0, 1.0), (1.0, 2.0)])], false);
    match r {
        Err(e @ PlotError::Io { .. }) => {
            let s = e.to_string();
            assert!(s.contains("x.png") && !s.contains('\n'), "{s}");
        }
        other => panic!("expected Io error, got {other:?}"),
    }
}
