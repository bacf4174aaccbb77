//! Skeleton updates (value backups interpolated on a cross's fixed pivots, kept only while
//! a hold-out check passes) against plain training, on small point-mass-acc grids.

mod common;

use common::{sets, train_and_evaluate, PMA_SMALL};
use coordinator::ttpi::TrainState;

fn train(sets: &[&str]) -> (TrainState, f64) {
    let (_, st, report) = train_and_evaluate("point-mass-acc", sets, 20);
    (st, report.success_rate)
}

/// The small point-mass-acc case with a skeleton check at its value tolerance.
fn with(extra: &[&'static str]) -> Vec<&'static str> {
    sets(&sets(&PMA_SMALL, &["skeleton_tol=1e-3"]), extra)
}

#[test]
fn skeleton_updates_replace_most_crosses_with_fewer_policy_queries() {
    let (plain, s_plain) = train(&with(&[
        "value_updates=40",
        "skeleton_updates=0",
        "max_iterations=5",
    ]));
    let (skel, s_skel) = train(&with(&[
        "value_updates=4",
        "skeleton_updates=9",
        "max_iterations=5",
    ]));
    let kept: usize = skel.history.iter().map(|r| r.skeleton_updates).sum();
    let evals = |st: &TrainState| st.history.iter().map(|r| r.value_evals).sum::<usize>();
    assert!(
        kept >= 90,
        "only {kept} of 180 skeleton updates passed their check"
    );
    assert_eq!(plain.history.iter().map(|r| r.skeleton_updates).sum::<usize>(), 0);
    let queries = |st: &TrainState| st.history.iter().map(|r| r.policy_queries).sum::<usize>();
    // Measured: 162 of 180 kept; 3.5e5 against 4.8e5 evaluations (each check costs its
    // 500 hold-out points, a large share on this small grid); 3.3e4 against 7.3e4 policy
    // queries, the dear part of a backup at full size; success 70 % against 65 %.
    assert!(
        evals(&skel) < evals(&plain),
        "evaluations {} vs plain {}",
        evals(&skel),
        evals(&plain)
    );
    assert!(
        2 * queries(&skel) < queries(&plain),
        "policy queries {} vs plain {}",
        queries(&skel),
        queries(&plain)
    );
    assert!(
        s_skel + 0.1 >= s_plain,
        "success plain {s_plain}, skeleton {s_skel}"
    );
}

#[test]
fn a_skeleton_update_that_fails_its_check_changes_nothing() {
    // A check no update can pass: every skeleton update is dropped, so V, A and the pivots
    // are those of plain training bit for bit (only the evaluation counts differ).
    let (plain, _) = train(&with(&[
        "value_updates=3",
        "skeleton_updates=0",
        "max_iterations=3",
    ]));
    let (strict, _) = train(&with(&[
        "value_updates=3",
        "max_iterations=3",
        "skeleton_updates=5",
        "skeleton_tol=1e-15",
    ]));
    assert_eq!(
        strict.history.iter().map(|r| r.skeleton_updates).sum::<usize>(),
        0
    );
    assert_eq!(strict.value, plain.value);
    assert_eq!(strict.advantage, plain.advantage);
    assert_eq!(strict.value_pivots, plain.value_pivots);
}
