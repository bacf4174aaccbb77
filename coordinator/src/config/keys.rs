//! The table of every config key and its meaning (`ttpi systems`, error messages).

/// The keys of [`TtpiConfig`] with their meaning, for `ttpi systems` and error messages.
pub const CONFIG_KEYS: &[(&str, &str)] = &[
    ("value_tol", "relative accuracy of each value cross"),
    ("advantage_tol", "relative accuracy of each advantage cross"),
    ("max_rank", "maximum TT rank of any cross"),
    (
        "value_max_rank",
        "maximum TT rank of the value crosses and V's rounding (0 = max_rank)",
    ),
    (
        "value_updates",
        "value updates (Bellman crosses) per policy iteration",
    ),
    (
        "skeleton_updates",
        "extra backups after each value cross on its pivots (no pivot search)",
    ),
    (
        "skeleton_tol",
        "hold-out error a skeleton update may have (0 = value_tol)",
    ),
    ("max_iterations", "policy iterations at most"),
    (
        "convergence_tol",
        "stop when the relative value change is below this",
    ),
    (
        "round_tol",
        "relative accuracy of rounding after policy evaluation",
    ),
    ("beam", "TTGO beam width K for the policy"),
    ("ttgo_refine", "TTGO coordinate-refinement passes after the beam"),
    (
        "lookahead",
        "acting: passes of exact one-step lookahead polish after TTGO (0 = off)",
    ),
    (
        "train_beam",
        "TTGO beam width K of the policy queried inside training",
    ),
    (
        "train_ttgo_refine",
        "TTGO refinement passes of the policy queried inside training",
    ),
    (
        "box_guard",
        "when acting, keep the next state in the state box (shrink actions toward the baseline)",
    ),
    ("interp", "interpolation of continuous variables: linear or cubic"),
    (
        "advantage_interp",
        "interpolation of V inside the advantage: linear or cubic",
    ),
    ("warm_start", "warm-start each cross from the previous pivots"),
    ("max_evals", "unique evaluations per cross at most"),
    ("max_sweeps", "sweeps per cross at most"),
    ("holdout", "hold-out check points per cross"),
    ("seed", "seed of every randomised step"),
    ("threads", "in-process worker threads (0 = all cores)"),
    (
        "stochastic",
        "train on the expectation over the system's noise (paper 2.9), not the nominal model",
    ),
    (
        "action_hold",
        "training model: each action held for this many steps (1 = the system's step)",
    ),
    (
        "backup",
        "value updates: policy (B^pi V of the TTGO policy) or max (max over every action)",
    ),
    (
        "backup_actions",
        "max backup: evenly spaced nodes tried per action variable (0 = all)",
    ),
    (
        "lookahead_table",
        "acting: the lookahead also tries a table of this many nodes per action variable first (0 = off)",
    ),
    (
        "bond_order",
        "cross bond updates: sequential, or even-odd (experimental: fewer cluster round trips, worse on hard crosses)",
    ),
    ("value_rook_passes", "rook passes per bond update of the value crosses (library default: 1)"),
    (
        "advantage_rook_passes",
        "rook passes per bond update of the advantage crosses (library default: 1)",
    ),
    (
        "cross_pivot_margin",
        "pivot truncation of every cross as a fraction of its tolerance, in (0, 1] (library default: 0.25)",
    ),
    (
        "advantage_round",
        "acting: round A to this relative accuracy before TTGO, in (0, 1); 0 = off (faster queries, some loss of quality)",
    ),
    (
        "cross_mid_sweep_stop",
        "true: every cross stops inside a half-sweep once its hold-out agrees (library default: true)",
    ),
    (
        "ttgo_refine_window",
        "acting: TTGO refinement tries the 2w+1 nodes nearest each continuous action's index; 0 = every node",
    ),
    (
        "train_lookahead",
        "training: polish each training policy action by this many coordinate passes on the exact one-step value (0 = off)",
    ),
    (
        "lookahead_hold",
        "acting: the lookahead holds each trial action this many steps before V (0 = action_hold)",
    ),
];
