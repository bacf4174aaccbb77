//! Renders one sample of each plot for visual inspection:
//! `cargo run -p plot --example samples -- OUT_DIR` writes OUT_DIR/sample-*.png.

use std::path::PathBuf;

fn main() -> Result<(), plot::PlotError> {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| ".".into()));
    let grid = |n: usize, lo: f64, hi: f64| -> Vec<f64> {
        (0..n)
            .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
            .collect()
    };

    // A pendulum-like value function slice over (angle, velocity), with one hole.
    let (xs, ys) = (
        grid(60, -std::f64::consts::PI, std::f64::consts::PI),
        grid(40, -8.0, 8.0),
    );
    let mut v: Vec<f64> = ys
        .iter()
        .flat_map(|&w| xs.iter().map(move |&th| -(1.0 - th.cos()) - 0.02 * w * w))
        .collect();
    v[40 * 20 + 30] = f64::NAN;
    plot::heatmap(
        &dir.join("sample-heatmap.png"),
        "Value function V(θ, ω), iteration 12",
        "angle θ [rad]",
        "angular velocity ω [rad/s]",
        &xs,
        &ys,
        &v,
    )?;

    // Point-mass rollouts around two obstacles towards a goal.
    let paths: Vec<Vec<(f64, f64)>> = (0..8)
        .map(|k| {
            let (x0, y0) = (-1.0 + 0.25 * k as f64, -1.0);
            (0..=60)
                .map(|i| {
                    let t = i as f64 / 60.0;
                    let bend = 0.4 * (std::f64::consts::PI * t).sin() * if k % 2 == 0 { 1.0 } else { -1.0 };
                    (x0 + t * (0.8 - x0) + bend, y0 + t * (0.9 - y0))
                })
                .collect()
        })
        .collect();
    plot::trajectories(
        &dir.join("sample-trajectories.png"),
        "Point-mass rollouts (8 starts)",
        "x [m]",
        "y [m]",
        &paths,
        &[(0.0, 0.0, 0.25), (0.6, 0.3, 0.15)],
        Some((0.8, 0.9)),
        None,
    )?;

    let ranks: Vec<(f64, f64)> = (0..15).map(|i| (i as f64, (3 + i.min(9)) as f64)).collect();
    let resid: Vec<(f64, f64)> = (0..15).map(|i| (i as f64, 2.0 * 0.45f64.powi(i))).collect();
    plot::series(
        &dir.join("sample-series.png"),
        "TTPI convergence",
        "iteration",
        &[("max TT rank", ranks.clone()), ("Bellman residual", resid)],
        true,
    )?;
    plot::series(
        &dir.join("sample-series-linear.png"),
        "TT ranks",
        "iteration",
        &[("max TT rank", ranks)],
        false,
    )?;

    let traj: Vec<(f64, f64, f64)> = (0..120)
        .map(|i| {
            let t = i as f64 / 119.0;
            (0.3 * t, 0.1 * (3.0 * t).sin(), 1.2 * t)
        })
        .collect();
    plot::poses(
        &dir.join("sample-poses.png"),
        "Planar pushing: slider poses",
        &traj,
        0.025,
        Some((0.3, 0.0, std::f64::consts::FRAC_PI_2)),
    )?;
    Ok(())
}
