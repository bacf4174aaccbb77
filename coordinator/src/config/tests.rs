//! Tests of the config: keys, overrides, validation, the TOML round trip.

use super::*;

/// One `key=value` override, as `--set` gives it.
fn set(k: &str, v: &str) -> BTreeMap<String, String> {
    BTreeMap::from([(k.to_string(), v.to_string())])
}

/// value_max_rank caps the value crosses only when set, and is left out of the
/// serialised config at 0 (so policy files of runs without it do not change).
#[test]
fn value_max_rank_is_a_key_and_absent_from_files_at_zero() {
    let mut c = TtpiConfig::default();
    assert_eq!(c.value_rank_cap(), c.max_rank);
    assert!(!serde_json::to_string(&c).unwrap().contains("value_max_rank"));
    let mut p = BTreeMap::new();
    p.insert("value_max_rank".to_string(), "10".to_string());
    assert!(c.apply(&p).unwrap().is_empty());
    assert_eq!((c.value_rank_cap(), c.max_rank), (10, 100));
    let text = serde_json::to_string(&c).unwrap();
    assert!(text.contains("\"value_max_rank\":10"));
    let back: TtpiConfig = serde_json::from_str(&text).unwrap();
    assert_eq!(back, c);
    p.insert("value_max_rank".to_string(), "x".to_string());
    assert!(c.apply(&p).unwrap_err().contains("value_max_rank"));
}

/// `advantage_round` is absent from files at 0 (so their bytes do not change), reaches
/// only the acting policy, and is refused outside (0, 1).
#[test]
fn advantage_round_is_an_acting_option_absent_at_its_default() {
    let mut c = TtpiConfig::default();
    assert!(!serde_json::to_string(&c).unwrap().contains("advantage_round"));
    let mut p = BTreeMap::new();
    p.insert("advantage_round".to_string(), "1e-3".to_string());
    assert!(c.apply(&p).unwrap().is_empty());
    assert_eq!(c.policy_options().round_tol, 1e-3);
    assert_eq!(c.training_policy_options().round_tol, 0.0);
    let text = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<TtpiConfig>(&text).unwrap(), c);
    for bad in ["1", "1.5", "-0.1", "nan"] {
        p.insert("advantage_round".to_string(), bad.to_string());
        let e = c.apply(&p).unwrap_err();
        assert!(e.contains("advantage_round"), "{bad}: {e}");
    }
}

/// `train_lookahead` is absent from files at 0 and refused above 64 and where training
/// has no policy backup to polish (`backup = max`, stochastic).
#[test]
fn train_lookahead_is_bounded_and_refused_without_a_policy_backup() {
    let mut c = TtpiConfig::default();
    assert!(!serde_json::to_string(&c).unwrap().contains("train_lookahead"));
    c.apply(&set("train_lookahead", "2")).unwrap();
    assert_eq!(c.train_lookahead, 2);
    let text = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<TtpiConfig>(&text).unwrap(), c);
    for (k, v) in [
        ("train_lookahead", "65"),
        ("backup", "max"),
        ("stochastic", "true"),
    ] {
        let e = c.clone().apply(&set(k, v)).unwrap_err();
        assert!(e.contains("train_lookahead"), "{k}={v}: {e}");
    }
}

/// `lookahead_hold` is absent from files at 0, where the lookahead holds for the
/// training model's `action_hold`, and is refused above its bound.
#[test]
fn the_lookahead_hold_defaults_to_the_training_hold() {
    let mut c = TtpiConfig::default();
    assert!(!serde_json::to_string(&c).unwrap().contains("lookahead_hold"));
    c.apply(&set("action_hold", "4")).unwrap();
    assert_eq!(c.acting_hold(), 4);
    c.apply(&set("lookahead_hold", "10")).unwrap();
    assert_eq!((c.acting_hold(), c.action_hold), (10, 4));
    let text = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<TtpiConfig>(&text).unwrap(), c);
    let e = c.clone().apply(&set("lookahead_hold", "1001")).unwrap_err();
    assert_eq!(e, "config key 'lookahead_hold' = 1001 must be at most 1000");
}

/// Every documented key has a default value to show (`ttpi systems`) and to override,
/// including those a file leaves out; every key of the table is documented.
#[test]
fn every_config_key_has_a_default_in_the_value_table() {
    let t = TtpiConfig::default().value_table().unwrap();
    for (k, _) in CONFIG_KEYS {
        assert!(t.contains_key(*k), "{k} has no default in the value table");
    }
    for k in t.keys() {
        assert!(CONFIG_KEYS.iter().any(|(d, _)| d == k), "{k} is not documented");
    }
}

/// `ttgo_refine_window` is absent from files at 0, reaches only the acting policy, and
/// is refused above its bound or when not a count.
#[test]
fn the_refinement_window_is_an_acting_option_absent_at_its_default() {
    let mut c = TtpiConfig::default();
    assert!(!serde_json::to_string(&c).unwrap().contains("ttgo_refine_window"));
    let mut p = BTreeMap::new();
    p.insert("ttgo_refine_window".to_string(), "2".to_string());
    assert!(c.apply(&p).unwrap().is_empty());
    assert_eq!(c.policy_options().refine_window, 2);
    assert_eq!(c.training_policy_options().refine_window, 0);
    let text = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<TtpiConfig>(&text).unwrap(), c);
    for bad in ["-1", "x", "1e9"] {
        p.insert("ttgo_refine_window".to_string(), bad.to_string());
        let e = c.apply(&p).unwrap_err();
        assert!(e.contains("ttgo_refine_window"), "{bad}: {e}");
    }
}

/// The cross keys are settable, absent from files at their defaults (3, 3, 1), round
/// trip, and refused out of range.
#[test]
fn cross_keys_are_absent_from_files_at_their_defaults() {
    let mut c = TtpiConfig::default();
    let text = serde_json::to_string(&c).unwrap();
    for k in [
        "value_rook_passes",
        "advantage_rook_passes",
        "cross_pivot_margin",
        "cross_mid_sweep_stop",
    ] {
        assert!(!text.contains(k), "{k} written at its default");
    }
    assert!(
        !crate::ttpi::cross_opts(&c, true, None, 0).mid_sweep_stop,
        "TTPI's default"
    );
    let mut p = BTreeMap::new();
    p.insert("advantage_rook_passes".to_string(), "1".to_string());
    p.insert("cross_pivot_margin".to_string(), "0.5".to_string());
    p.insert("cross_mid_sweep_stop".to_string(), "true".to_string());
    assert!(c.apply(&p).unwrap().is_empty());
    assert!(c.cross_mid_sweep_stop && crate::ttpi::cross_opts(&c, false, None, 0).mid_sweep_stop);
    assert!(serde_json::to_string(&c)
        .unwrap()
        .contains("\"cross_mid_sweep_stop\":true"));
    assert_eq!(
        (c.value_rook_passes, c.advantage_rook_passes, c.cross_pivot_margin),
        (3, 1, 0.5)
    );
    let text = serde_json::to_string(&c).unwrap();
    assert!(text.contains("\"advantage_rook_passes\":1") && text.contains("\"cross_pivot_margin\":0.5"));
    assert_eq!(serde_json::from_str::<TtpiConfig>(&text).unwrap(), c);
    let opts = crate::ttpi::cross_opts(&c, false, None, 0);
    assert_eq!(
        (opts.rook_passes, opts.pivot_margin, opts.min_pivot_margin),
        (1, 0.5, 0.5)
    );
    assert_eq!(crate::ttpi::cross_opts(&c, true, None, 0).rook_passes, 3);
    for (k, v) in [
        ("cross_pivot_margin", "0"),
        ("cross_pivot_margin", "1.5"),
        ("value_rook_passes", "0"),
    ] {
        let mut p = BTreeMap::new();
        p.insert(k.to_string(), v.to_string());
        assert!(
            TtpiConfig::default().apply(&p).unwrap_err().contains(k),
            "{k} = {v} accepted"
        );
    }
}

#[test]
fn apply_overrides_and_reports_errors() {
    let mut c = TtpiConfig::default();
    let mut p = BTreeMap::new();
    p.insert("beam".to_string(), "7".to_string());
    p.insert("interp".to_string(), "linear".to_string());
    p.insert("actuators".to_string(), "8".to_string());
    let rest = c.apply(&p).unwrap();
    assert_eq!(c.beam, 7);
    assert_eq!(c.interp_kind().unwrap(), Interp::Linear);
    assert_eq!(rest.len(), 1);
    let mut p = BTreeMap::new();
    p.insert("beam".to_string(), "-1".to_string());
    assert!(c.apply(&p).unwrap_err().contains("beam"));
    let mut p = BTreeMap::new();
    p.insert("value_tol".to_string(), "2".to_string());
    assert!(c.apply(&p).unwrap_err().contains("value_tol"));
    let mut p = BTreeMap::new();
    p.insert("bond_order".to_string(), "random".to_string());
    assert!(c
        .apply(&p)
        .unwrap_err()
        .contains("'bond_order' = 'random' must be"));
    p.insert("bond_order".to_string(), "even-odd".to_string());
    c.apply(&p).unwrap();
    assert_eq!(c.bond_order_kind().unwrap(), tt::cross::BondOrder::EvenOdd);
    assert!(TtpiConfig::resolve(&[], Some("nope = 1"), &BTreeMap::new()).is_err());
    // Precedence: defaults < system < file < --set.
    let mut sets = BTreeMap::new();
    sets.insert("beam".to_string(), "9".to_string());
    sets.insert("actuators".to_string(), "8".to_string());
    let c = TtpiConfig::resolve(
        &[("value_tol", "1e-4"), ("beam", "3")],
        Some("value_tol = 0.002"),
        &sets,
    )
    .unwrap();
    assert_eq!((c.value_tol, c.beam), (0.002, 9));
    assert!(TtpiConfig::resolve(&[], Some("bogus = 1"), &BTreeMap::new())
        .unwrap_err()
        .contains("bogus"));
    assert!(TtpiConfig::is_key("beam") && !TtpiConfig::is_key("actuators"));
    assert_eq!(
        TtpiConfig::resolve(&[], Some("beam = 3"), &BTreeMap::new())
            .unwrap()
            .beam,
        3
    );
}

#[test]
fn training_model_keys_are_checked() {
    let mut c = TtpiConfig::default();
    assert!(!c.max_backup().unwrap());
    c.apply(&set("backup", "max")).unwrap();
    assert!(c.max_backup().unwrap());
    let e = c.apply(&set("backup", "greedy")).unwrap_err();
    assert_eq!(e, "config key 'backup' = 'greedy' must be policy or max");
    let e = c.apply(&set("action_hold", "0")).unwrap_err();
    assert_eq!(e, "config key 'action_hold' = 0 must be at least 1");
    c.apply(&set("action_hold", "10")).unwrap();
    assert_eq!(c.action_hold, 10);
    let e = c.apply(&set("lookahead_table", "5")).unwrap_err();
    assert_eq!(
        e,
        "config key 'lookahead_table' = 5 needs lookahead >= 1 (or set lookahead_table=0)"
    );
    c.apply(&set("lookahead", "1")).unwrap();
    c.apply(&set("lookahead_table", "5")).unwrap();
    assert_eq!((c.lookahead, c.lookahead_table), (1, 5));
    // A policy file written before these keys existed reads as the paper's trainer.
    let mut table = toml::Table::try_from(TtpiConfig::default()).unwrap();
    for k in ["action_hold", "backup", "backup_actions", "lookahead_table"] {
        table.remove(k);
    }
    let old: TtpiConfig = table.try_into().unwrap();
    assert_eq!(
        (
            old.action_hold,
            old.backup.as_str(),
            old.backup_actions,
            old.lookahead_table
        ),
        (1, "policy", 0, 0)
    );
}
