//! The six systems of the systems issue (point-mass, point-mass-acc, pendulum, cart-pole,
//! pivoting, pushing) train, on a small grid, a policy that beats the system's trivial
//! baseline (`System::baseline_action`, e.g. zero input) on its own evaluation protocol: a
//! higher success rate by a margin and a higher discounted return.
//!
//! Training runs in process through [`Run`], exactly as `ttpi train` does (the system's
//! training defaults, then the `--set` pairs of the case). Grids are small so that each
//! case takes a few seconds in a debug build; the margins are the ones these grids reach
//! with room to spare (measured success on the given episodes in the comments).

mod common;

use coordinator::run::{evaluate_policy, parse_sets, Run};
use worker::rollout::EvalReport;

/// Trains `system` with the `key=value` strings `sets` and evaluates the policy and the
/// baseline on `episodes` episodes of the protocol (seed 0).
fn train_and_compare(system: &str, sets: &[&str], episodes: usize) -> (EvalReport, EvalReport) {
    let (run, _, trained) = common::train_and_evaluate(system, sets, episodes);
    let baseline = evaluate_policy(run.sys.as_ref(), None, episodes, 0).unwrap();
    (trained, baseline)
}

/// Asserts that `trained` beats `baseline` by `margin` in success rate and in return.
fn assert_beats(system: &str, trained: &EvalReport, baseline: &EvalReport, margin: f64) {
    assert!(
        trained.success_rate >= baseline.success_rate + margin,
        "{system}: success {} vs baseline {} (margin {margin})",
        trained.success_rate,
        baseline.success_rate
    );
    let (tr, br) = (trained.extras["return"], baseline.extras["return"]);
    assert!(tr > br, "{system}: return {tr} <= baseline {br}");
}

#[test]
fn point_mass_reaches_the_goal_around_the_obstacle() {
    // 41 x 41 states, 11 x 11 velocities: 100 % reached, no collision (coarser state grids
    // stop short of the 0.05 goal radius: the speed cost wins over the last cell).
    let sets = [
        "state_nodes=41",
        "action_nodes=11",
        "value_tol=1e-3",
        "round_tol=1e-3",
        "advantage_tol=1e-3",
        "value_updates=40",
        "max_iterations=10",
    ];
    let (t, b) = train_and_compare("point-mass", &sets, 30);
    assert_beats("point-mass", &t, &b, 0.9);
    assert_eq!(
        t.extras["collision_episodes"], 0.0,
        "a trained rollout entered the obstacle"
    );
}

#[test]
fn point_mass_acc_beats_standing_still() {
    // 15 x 15 x 9 x 9 states, 5 x 5 accelerations, 5 iterations: 65 % reached.
    let sets = common::sets(
        &common::PMA_SMALL,
        &["value_updates=40", "skeleton_updates=0", "max_iterations=5"],
    );
    let (t, b) = train_and_compare("point-mass-acc", &sets, 20);
    assert_beats("point-mass-acc", &t, &b, 0.3);
}

#[test]
fn pendulum_swings_up() {
    // 40 x 40 states, 11 torques: 57 % hold upright for the last second (baseline 0 %).
    let sets = [
        "theta_nodes=40",
        "omega_nodes=40",
        "torque_nodes=11",
        "value_tol=1e-3",
        "round_tol=1e-3",
        "advantage_tol=1e-3",
        "value_updates=40",
        "max_iterations=10",
    ];
    let (t, b) = train_and_compare("pendulum", &sets, 30);
    assert_beats("pendulum", &t, &b, 0.3);
}

#[test]
fn cart_pole_swings_up_and_balances() {
    // 20^4 states, the system's own recipe otherwise (10-step held model, max backup over
    // 21 of 101 forces, exact held lookahead when acting): 50 % of 20 episodes balance
    // for the last 2 s (baseline 0 %); 6.7 s in a release build.
    let sets = ["state_nodes=20"];
    let (t, b) = train_and_compare("cart-pole", &sets, 20);
    assert_beats("cart-pole", &t, &b, 0.3);
}

#[test]
fn pivoting_reaches_the_desired_angle() {
    // 12 nodes per state, 7 per action, the system's own recipe otherwise (10-step held
    // model, max backup over 5 nodes per action variable, the table and one lookahead
    // pass when acting): 100 % of 30 episodes within 0.05 rad at 2 s (baseline 0 %);
    // 6.2 s in a release build with the evaluation.
    let sets = ["state_nodes=12", "action_nodes=7"];
    let (t, b) = train_and_compare("pivoting", &sets, 30);
    assert_beats("pivoting", &t, &b, 0.6);
}

#[test]
fn pushing_brings_the_slider_home() {
    // 10 nodes per continuous state, 5 velocities, 3 iterations: 85 % of 1000 episodes
    // with TTGO alone. The system's acting default, one pass of lookahead polish, is for
    // its 100-node grid: on this 10-node V it reached 14 % (of 50).
    let sets = [
        "lookahead=0",
        "state_nodes=10",
        "vel_nodes=5",
        "max_iterations=3",
        "value_updates=20",
        "max_rank=20",
        "value_tol=1e-2",
        "round_tol=1e-2",
        "advantage_tol=1e-2",
    ];
    let (t, b) = train_and_compare("pushing", &sets, 50);
    assert_beats("pushing", &t, &b, 0.5);
}

#[test]
fn plot_draws_the_pushing_poses_and_the_point_mass_rollouts() {
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("systems_plot");
    let _ = std::fs::remove_dir_all(&out);
    for (system, sets, want) in [
        (
            "pushing",
            &[
                "state_nodes=10",
                "vel_nodes=5",
                "max_iterations=2",
                "value_updates=5",
            ][..],
            &[
                "poses.png",
                "poses_2.png",
                "poses_3.png",
                "poses_4.png",
                "rollouts.png",
            ][..],
        ),
        (
            "point-mass",
            &[
                "state_nodes=21",
                "action_nodes=5",
                "max_iterations=2",
                "value_updates=5",
            ][..],
            &["rollouts.png", "value.png"][..],
        ),
    ] {
        let mut run = Run::prepare(system, &parse_sets(sets).unwrap(), None, None).unwrap();
        let (st, _) = run.train(&mut |_, _, _| Ok(())).unwrap();
        let dir = out.join(system);
        let written = coordinator::plot_cmd::plot_policy(&run.policy_file(&st), &dir, 4, 0).unwrap();
        for name in want {
            let p = dir.join(name);
            assert!(written.contains(&p), "{system}: {name} not written: {written:?}");
            let bytes = std::fs::read(&p).unwrap();
            assert!(bytes.starts_with(b"\x89PNG"), "{system}: {name} is not a PNG");
        }
        // Only pushing has slider poses.
        assert_eq!(dir.join("poses.png").exists(), system == "pushing");
    }
}
