//! TTPI hyperparameters: every option is a key with a documented default, settable by
//! `--set key=value` or a TOML file.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use tt::Interp;

mod keys;
pub use keys::CONFIG_KEYS;

/// Hyperparameters of a TTPI run (paper Algorithm 2 plus the speed options).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TtpiConfig {
    /// Relative accuracy of each value-function cross (paper: 1e-3).
    pub value_tol: f64,
    /// Relative accuracy of each advantage-function cross.
    pub advantage_tol: f64,
    /// Maximum TT rank of any cross (paper: 100).
    pub max_rank: usize,
    /// Value updates per policy iteration, n_v (paper Alg. 2). Each is one cross of the
    /// Bellman operator of the current policy, warm-started from the last one's pivots.
    pub value_updates: usize,
    /// Extra backups after each value cross, interpolated on that cross's pivots with no
    /// pivot search (`tt::cross::interpolate`): `sum r n r` evaluations each instead of a
    /// cross's many sweeps, and the same grid states every time, so their policy queries
    /// are cached. 0 = every backup is a full cross.
    pub skeleton_updates: usize,
    /// A skeleton update is kept while its relative RMS error on a fixed hold-out sample
    /// of the true backup is at most this; 0 = `value_tol` (the cross's own hold-out test).
    pub skeleton_tol: f64,
    /// Policy iterations at most.
    pub max_iterations: usize,
    /// Stop when ||V_k - V_{k-1}|| / ||V_{k-1}|| falls below this (delta_max).
    pub convergence_tol: f64,
    /// Relative accuracy of the TT rounding after policy evaluation.
    pub round_tol: f64,
    /// Beam width K of TTGO for the policy.
    pub beam: usize,
    /// When acting (eval, act, plot, serve), shrink an action whose next state would
    /// leave the state box toward the baseline action (worker::guard): V is only known in
    /// the box, and past its edge it reads as the edge, which makes pushing out look free.
    /// Training keeps the plain greedy policy: on hard-move(8) guarding it too gave the
    /// same mu (0.937 against 0.933) for 10x more value-cross evaluations.
    pub box_guard: bool,
    /// Coordinate-refinement passes of TTGO after its beam (each costs about one beam
    /// item: O(sum n r^2) per state).
    pub ttgo_refine: usize,
    /// Passes of one-step lookahead polish of the acting policy's action (worker::
    /// lookahead): coordinate search on the exact `R + gamma V(f(s, a))`, sum(n_i) steps
    /// and V evaluations per pass and state; 0 = off. Training never polishes (its
    /// policy queries are thousands per iteration and feed only V's backups).
    pub lookahead: usize,
    /// Beam width K of the TTGO queries inside training (the acting policy uses `beam`):
    /// training asks for thousands of states per iteration, acting for one per step.
    pub train_beam: usize,
    /// Refinement passes of the TTGO queries inside training (acting: `ttgo_refine`).
    pub train_ttgo_refine: usize,
    /// Interpolation of continuous variables: "linear" or "cubic".
    pub interp: String,
    /// Interpolation of V inside the advantage A = R + gamma (V(f(s, a)) - V(s)):
    /// "linear" or "cubic".
    pub advantage_interp: String,
    /// Warm-start every cross from the previous one's pivots.
    pub warm_start: bool,
    /// Budget of unique evaluations per cross.
    pub max_evals: usize,
    /// Sweeps per cross at most.
    pub max_sweeps: usize,
    /// Hold-out points per cross (convergence check on points not used as pivots).
    pub holdout: usize,
    /// Seed of every randomised step.
    pub seed: u64,
    /// Worker threads for in-process evaluation (0 = all cores).
    pub threads: usize,
    /// Train on the expectation over the system's noise (stochastic TTPI, paper 2.9,
    /// [`crate::stochastic`]) instead of its nominal model. No effect on the result for
    /// a system without noise variables other than the different algorithm.
    pub stochastic: bool,
    /// Training model: every action held for this many steps ([`worker::held::Held`]):
    /// one backup looks `action_hold` steps ahead and interpolates V once for them. The
    /// acting policy still decides every step. 1 = the system's own step.
    #[serde(default = "one")]
    pub action_hold: usize,
    /// The value updates' backup: "policy" (the paper's: B^pi V of the TTGO policy,
    /// fixed for an iteration) or "max" (value iteration: `max_a R + gamma V(f(s, a))`
    /// over every action of the grid, for small action grids; no policy queries).
    #[serde(default = "policy_backup")]
    pub backup: String,
    /// Per action variable, how many evenly spaced grid nodes the max backup tries
    /// (0 = all). The acting policy still searches the whole grid.
    #[serde(default)]
    pub backup_actions: usize,
    /// Acting: before the lookahead's coordinate search, also try every action of the
    /// table of this many evenly spaced nodes per action variable (as `backup_actions`)
    /// and start from the best of them and TTGO's action; 0 = TTGO's action only. Needs
    /// `lookahead` > 0 (validated). Costs `n^da` held steps and V evaluations per state.
    #[serde(default)]
    pub lookahead_table: usize,
    /// The order of a cross's bond updates ([`tt::cross::BondOrder`]): "sequential" (one
    /// bond after the other) or "even-odd" (experimental: in a cross's first sweep the
    /// even bonds together, then the odd ones, one call of the evaluator per rook pass for
    /// a whole group, so a cluster waits for fewer round trips; hard-move(8) 2,987 ->
    /// 1,524 rounds, but pushing trains to 77.6 % instead of 100 %). Crosses run on the
    /// coordinator, so in process and on workers alike the same order gives the same
    /// policy.
    #[serde(default = "sequential")]
    pub bond_order: String,
    /// Maximum TT rank of the value crosses and of V's rounding; 0 = `max_rank`. A cap
    /// for systems whose V is smooth but whose policy, early on, is not: hard-move(24)'s
    /// value cross under the iteration-6 policy ran to rank 40 (970,699 evaluations, each
    /// a new policy query) where V had rank 9 one update before. Not written when 0, so
    /// files of runs without it are unchanged.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub value_max_rank: usize,
    /// Rook passes per bond update of the value crosses
    /// ([`tt::cross::CrossOptions::rook_passes`]). TTPI keeps 3, what its policies were
    /// validated with; the library's default is 1. Measured with 1 for both crosses
    /// (`ttpi bench --runs 1`, session 14): faster (hard-move(8) 4.2 s, (12) 11.4 s,
    /// cart-pole 74 s, point-mass-acc 16.6 s) but hard-move(4) 89 %, point-mass-acc 97 %,
    /// cart-pole 97 %, pushing 65.6 %, and hard-move(16) did not finish in 5 minutes (its
    /// advantage crosses ran to rank 40 and the 2 M evaluation budget). Not written when 3.
    #[serde(default = "three", skip_serializing_if = "is_three")]
    pub value_rook_passes: usize,
    /// The same for the advantage crosses. With 1 (the value crosses at 3), session 14:
    /// hard-move(4) 100 %, (8) 100 % in 3.7 s, (12) 100 % mu 0.95, but pushing 76 %,
    /// point-mass-acc 89 %, hard-move(16) stuck as above. Session 15: hard-move(16)'s
    /// stall was a blown-up cross at its budget (`tt::cross::MIXED_PIVOTS_BLOWUP`), and
    /// hard-move's training defaults now set 1 (every size 100 %). Not written when 3.
    #[serde(default = "three", skip_serializing_if = "is_three")]
    pub advantage_rook_passes: usize,
    /// Pivot truncation of every cross as a fraction of its tolerance
    /// ([`tt::cross::CrossOptions::pivot_margin`]); TTPI keeps 1 (the library's default is
    /// 0.25). Not written when 1.
    #[serde(default = "unit", skip_serializing_if = "is_unit")]
    pub cross_pivot_margin: f64,
    /// Acting (eval, act, plot, serve, bench): TTGO reads the policy off A rounded to
    /// this relative Frobenius accuracy (`tt::round::round`), 0 = off. The beam's cost
    /// grows with the square of A's ranks, and a budget-limited advantage cross leaves
    /// ranks the argmax does not need: hard-move(16)'s A of rank 40 rounds to ranks up
    /// to 20 at 1e-3, and a query costs ~10x less, at some cost in mu (README, Speed).
    /// Training never rounds. Not written when 0.
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub advantage_round: f64,
    /// Acting: the TTGO refinement tries only the `2 w + 1` nodes nearest each continuous
    /// action variable's current index (`tt::ttgo::TtgoOptions::refine_window`), 0 = every
    /// node. With `advantage_round=1e-3 beam=4 ttgo_refine=1` on hard-move(16), w = 2 keeps
    /// the full pass's mu (0.920 / 0.921) at about half its query time (README, Speed).
    /// Not written when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub ttgo_refine_window: usize,
    /// Training: each action of the policy queried inside training is polished by this
    /// many passes of coordinate search on the exact one-step value `R + gamma V_{k-1}(f)`
    /// (the acting `lookahead`'s search, [`worker::kernels::polish`]), 0 = TTGO's action
    /// as it is. Where A is too coarse to rank actions (hard-move(24): ranks 40 over 52
    /// variables) its argmax jumps between neighbouring states, and the value crosses of
    /// that policy blew up; polished, the value kept rank 3 (README, Speed). Costs
    /// `sum(n_i)` steps and V evaluations per pass and state. Not with `backup = max` or
    /// stochastic training (validated). Not written when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub train_lookahead: usize,
    /// Acting: the lookahead's trial actions are each held for this many steps, `Q(s, a)
    /// = R_m(s, a) + gamma^m V(f^m(s, a))` with `m = lookahead_hold` (a constant-action
    /// horizon before V takes over); 0 = the training model's `action_hold`. Why: one
    /// step moves hard-move's state by `dt^2 acc`, and the actions' one-step Q differ by
    /// less than V's own error, so the one-step polish follows V's error (curved paths:
    /// hard-move(32) mu 0.870); over 10 steps the exact rewards count 10x and the state
    /// moves ~50x further (mu 0.979). Costs `m` steps per trial. Not written when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub lookahead_hold: usize,
    /// Every cross stops inside a half-sweep once its hold-out agrees
    /// ([`tt::cross::CrossOptions::mid_sweep_stop`], the library's default since session
    /// 21); off in TTPI, whose policies were validated without it. Not written when off.
    #[serde(default, skip_serializing_if = "is_false")]
    pub cross_mid_sweep_stop: bool,
}

fn is_false(x: &bool) -> bool {
    !*x
}

fn is_zero(x: &usize) -> bool {
    *x == 0
}

fn is_zero_f64(x: &f64) -> bool {
    *x == 0.0
}

fn three() -> usize {
    3
}

fn is_three(x: &usize) -> bool {
    *x == 3
}

fn unit() -> f64 {
    1.0
}

fn is_unit(x: &f64) -> bool {
    *x == 1.0
}

/// At most this many actions are tried per state by the max backup (the workers' bound).
pub const MAX_BACKUP_ACTIONS: usize = worker::kernels::MAX_TABLE_ACTIONS;

fn policy_backup() -> String {
    "policy".into()
}

fn sequential() -> String {
    "sequential".into()
}

fn one() -> usize {
    1
}

/// Defaults, measured on catch-point (30 state nodes, 40 headings; 2-core CPU): with
/// `value_tol` 1e-3 the value ranks hit the cap of 100 within 8 iterations and the
/// policy degraded; 1e-2 keeps ranks near 40 and reached 77 % success in 20 s. Linear
/// interpolation is the default because cubic Lagrange weights are not a convex
/// combination: interpolate-then-discount stops being a contraction (Lebesgue constant
/// 1.25 > 1/gamma) and the value iteration diverged with it.
impl Default for TtpiConfig {
    fn default() -> Self {
        TtpiConfig {
            value_tol: 1e-2,
            advantage_tol: 1e-2,
            max_rank: 100,
            value_updates: 2,
            skeleton_updates: 0,
            skeleton_tol: 0.0,
            max_iterations: 25,
            convergence_tol: 1e-3,
            round_tol: 1e-2,
            beam: 10,
            box_guard: false,
            ttgo_refine: 3,
            lookahead: 0,
            train_beam: 10,
            train_ttgo_refine: 3,
            interp: "linear".into(),
            advantage_interp: "cubic".into(),
            warm_start: true,
            max_evals: 2_000_000,
            max_sweeps: 8,
            holdout: 500,
            seed: 0,
            threads: 0,
            stochastic: false,
            action_hold: 1,
            backup: policy_backup(),
            backup_actions: 0,
            lookahead_table: 0,
            bond_order: sequential(),
            value_rook_passes: three(),
            advantage_rook_passes: three(),
            cross_pivot_margin: unit(),
            advantage_round: 0.0,
            ttgo_refine_window: 0,
            train_lookahead: 0,
            lookahead_hold: 0,
            value_max_rank: 0,
            cross_mid_sweep_stop: false,
        }
    }
}

/// Largest `lookahead_hold`: each trial of the lookahead costs that many steps, and a
/// query must stay a query (hard-move's whole episode is 1000 steps).
pub const MAX_LOOKAHEAD_HOLD: usize = 1000;

/// Largest `ttgo_refine_window` (a window of `2 w + 1` nodes; wider than any grid is
/// every node anyway).
pub const MAX_REFINE_WINDOW: usize = 1 << 16;

impl TtpiConfig {
    /// Every key with its value, those a file leaves out at their defaults included.
    pub fn value_table(&self) -> Result<toml::Table, String> {
        let mut table = toml::Table::try_from(self).map_err(|e| e.to_string())?;
        // Keys left out of the serialised form at their default.
        for (k, v) in [
            ("value_max_rank", self.value_max_rank),
            ("ttgo_refine_window", self.ttgo_refine_window),
            ("train_lookahead", self.train_lookahead),
            ("lookahead_hold", self.lookahead_hold),
            ("value_rook_passes", self.value_rook_passes),
            ("advantage_rook_passes", self.advantage_rook_passes),
        ] {
            table.entry(k).or_insert(toml::Value::Integer(v as i64));
        }
        for (k, v) in [
            ("cross_pivot_margin", self.cross_pivot_margin),
            ("advantage_round", self.advantage_round),
        ] {
            table.entry(k).or_insert(toml::Value::Float(v));
        }
        table
            .entry("cross_mid_sweep_stop")
            .or_insert(toml::Value::Boolean(self.cross_mid_sweep_stop));
        Ok(table)
    }

    /// Applies `key=value` overrides for config keys; returns the pairs that are not
    /// config keys (system parameters) untouched.
    pub fn apply(&mut self, pairs: &BTreeMap<String, String>) -> Result<BTreeMap<String, String>, String> {
        let mut rest = BTreeMap::new();
        let mut table = self.value_table()?;
        for (k, v) in pairs {
            let Some(old) = table.get(k) else {
                rest.insert(k.clone(), v.clone());
                continue;
            };
            let new = match old {
                toml::Value::String(_) => toml::Value::String(v.clone()),
                toml::Value::Integer(_) => toml::Value::Integer(
                    v.parse::<u64>()
                        .ok()
                        .and_then(|x| i64::try_from(x).ok())
                        .ok_or_else(|| format!("config key '{k}': '{v}' is not a non-negative integer"))?,
                ),
                toml::Value::Float(_) => {
                    let x: f64 = v
                        .parse()
                        .map_err(|_| format!("config key '{k}': '{v}' is not a number"))?;
                    toml::Value::Float(x)
                }
                toml::Value::Boolean(_) => toml::Value::Boolean(
                    v.parse()
                        .map_err(|_| format!("config key '{k}': '{v}' is not true or false"))?,
                ),
                _ => return Err(format!("config key '{k}' cannot be set from the command line")),
            };
            table.insert(k.clone(), new);
        }
        let c: TtpiConfig = table
            .try_into()
            .map_err(|e: toml::de::Error| format!("config: {}", e.message()))?;
        c.validate()?;
        *self = c;
        Ok(rest)
    }

    /// Steps the acting lookahead holds each trial action for (`lookahead_hold`, or the
    /// training model's `action_hold` when it is 0).
    pub fn acting_hold(&self) -> usize {
        if self.lookahead_hold == 0 {
            self.action_hold
        } else {
            self.lookahead_hold
        }
    }

    /// The rank cap of the value crosses and of V's rounding.
    pub fn value_rank_cap(&self) -> usize {
        if self.value_max_rank == 0 {
            self.max_rank
        } else {
            self.value_max_rank
        }
    }

    /// True when `key` names a hyperparameter (as opposed to a system parameter).
    pub fn is_key(key: &str) -> bool {
        CONFIG_KEYS.iter().any(|(k, _)| *k == key)
    }

    /// The configuration of a run, by precedence: generic defaults, then the system's
    /// training defaults, then a TOML file's keys, then `--set` pairs (keys that are not
    /// hyperparameters are system parameters and are skipped here).
    pub fn resolve(
        system_defaults: &[(&str, &str)],
        file: Option<&str>,
        sets: &BTreeMap<String, String>,
    ) -> Result<Self, String> {
        let mut c = TtpiConfig::default();
        let sys: BTreeMap<String, String> = system_defaults
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        let unknown = c.apply(&sys)?;
        if let Some(k) = unknown.keys().next() {
            return Err(format!("system training default '{k}' is not a hyperparameter"));
        }
        if let Some(text) = file {
            let given: toml::Table =
                toml::from_str(text).map_err(|e| format!("config file: {}", e.message()))?;
            let mut table = toml::Table::try_from(&c).map_err(|e| e.to_string())?;
            for (k, v) in given {
                if !table.contains_key(&k) {
                    return Err(format!("config file: unknown key '{k}'"));
                }
                table.insert(k, v);
            }
            c = table
                .try_into()
                .map_err(|e: toml::de::Error| format!("config file: {}", e.message()))?;
            c.validate()?;
        }
        c.apply(sets)?;
        Ok(c)
    }

    /// The hold-out error a skeleton update may have (`skeleton_tol`, 0 = `value_tol`).
    pub fn skeleton_check_tol(&self) -> f64 {
        if self.skeleton_tol > 0.0 {
            self.skeleton_tol
        } else {
            self.value_tol
        }
    }

    /// True for `backup = "max"`, false for "policy"; anything else is an error.
    pub fn max_backup(&self) -> Result<bool, String> {
        match self.backup.as_str() {
            "policy" => Ok(false),
            "max" => Ok(true),
            b => Err(format!("config key 'backup' = '{b}' must be policy or max")),
        }
    }

    /// Checks ranges; one-line errors.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |k: &str, v: f64| {
            if v.is_finite() && v > 0.0 && v < 1.0 {
                Ok(())
            } else {
                Err(format!("config key '{k}' = {v} must be in (0, 1)"))
            }
        };
        pos("value_tol", self.value_tol)?;
        pos("advantage_tol", self.advantage_tol)?;
        pos("convergence_tol", self.convergence_tol)?;
        pos("round_tol", self.round_tol)?;
        if !(self.cross_pivot_margin > 0.0 && self.cross_pivot_margin <= 1.0) {
            return Err(format!(
                "config key 'cross_pivot_margin' = {} must be in (0, 1]",
                self.cross_pivot_margin
            ));
        }
        if self.skeleton_tol != 0.0 {
            pos("skeleton_tol", self.skeleton_tol)?;
        }
        if self.advantage_round != 0.0 {
            pos("advantage_round", self.advantage_round)?;
        }
        for (k, v, lo) in [
            ("max_rank", self.max_rank, 1),
            ("value_updates", self.value_updates, 1),
            ("max_iterations", self.max_iterations, 1),
            ("beam", self.beam, 1),
            ("train_beam", self.train_beam, 1),
            ("max_evals", self.max_evals, 100),
            ("max_sweeps", self.max_sweeps, 1),
            ("action_hold", self.action_hold, 1),
            ("value_rook_passes", self.value_rook_passes, 1),
            ("advantage_rook_passes", self.advantage_rook_passes, 1),
        ] {
            if v < lo {
                return Err(format!("config key '{k}' = {v} must be at least {lo}"));
            }
        }
        if self.ttgo_refine_window > MAX_REFINE_WINDOW {
            return Err(format!(
                "config key 'ttgo_refine_window' = {} must be at most {MAX_REFINE_WINDOW}",
                self.ttgo_refine_window
            ));
        }
        if self.train_lookahead > worker::kernels::MAX_POLISH_PASSES {
            return Err(format!(
                "config key 'train_lookahead' = {} must be at most {}",
                self.train_lookahead,
                worker::kernels::MAX_POLISH_PASSES
            ));
        }
        if self.train_lookahead > 0 && (self.stochastic || self.max_backup()?) {
            return Err(format!(
                "config key 'train_lookahead' = {} polishes on the deterministic policy backup: not with {}",
                self.train_lookahead,
                if self.stochastic {
                    "stochastic = true"
                } else {
                    "backup = max"
                }
            ));
        }
        if self.lookahead_hold > MAX_LOOKAHEAD_HOLD {
            return Err(format!(
                "config key 'lookahead_hold' = {} must be at most {MAX_LOOKAHEAD_HOLD}",
                self.lookahead_hold
            ));
        }
        if self.lookahead_table > 0 && self.lookahead == 0 {
            return Err(format!(
                "config key 'lookahead_table' = {} needs lookahead >= 1 (or set lookahead_table=0)",
                self.lookahead_table
            ));
        }
        self.interp_kind()?;
        self.advantage_interp_kind()?;
        self.max_backup()?;
        self.bond_order_kind()?;
        Ok(())
    }

    /// The bond order as a [`tt::cross::BondOrder`].
    pub fn bond_order_kind(&self) -> Result<tt::cross::BondOrder, String> {
        match self.bond_order.as_str() {
            "sequential" => Ok(tt::cross::BondOrder::Sequential),
            "even-odd" => Ok(tt::cross::BondOrder::EvenOdd),
            o => Err(format!(
                "config key 'bond_order' = '{o}' must be 'sequential' or 'even-odd'"
            )),
        }
    }

    /// How the policy queried inside training is read off the advantage: its own beam
    /// and refinement, never the box guard (see `box_guard`).
    pub fn training_policy_options(&self) -> worker::policy::PolicyOptions {
        worker::policy::PolicyOptions {
            beam: self.train_beam,
            box_guard: false,
            refine_passes: self.train_ttgo_refine,
            round_tol: 0.0,
            refine_window: 0,
        }
    }

    /// How the acting policy (eval, act, plot, serve) is read off the advantage.
    pub fn policy_options(&self) -> worker::policy::PolicyOptions {
        worker::policy::PolicyOptions {
            beam: self.beam,
            box_guard: self.box_guard,
            refine_passes: self.ttgo_refine,
            round_tol: self.advantage_round,
            refine_window: self.ttgo_refine_window,
        }
    }

    /// The interpolation as a [`tt::Interp`].
    pub fn interp_kind(&self) -> Result<Interp, String> {
        parse_interp("interp", &self.interp)
    }

    /// The advantage's interpolation of V as a [`tt::Interp`].
    pub fn advantage_interp_kind(&self) -> Result<Interp, String> {
        parse_interp("advantage_interp", &self.advantage_interp)
    }
}

fn parse_interp(key: &str, v: &str) -> Result<Interp, String> {
    match v {
        "linear" => Ok(Interp::Linear),
        "cubic" => Ok(Interp::Cubic),
        other => Err(format!(
            "config key '{key}' = '{other}' must be 'linear' or 'cubic'"
        )),
    }
}

#[cfg(test)]
mod tests;
