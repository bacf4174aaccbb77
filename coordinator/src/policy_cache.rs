//! The actions of grid states under a fixed policy, each computed once per iteration
//! ([`worker::state_actions`]), by the evaluator's policy (and polish) queries.

use std::time::Instant;

use worker::policy::PolicyOptions;
use worker::state_actions::StateActions;

use crate::dispatch::{Evaluator, Model};

/// Grid-state actions of one policy (one iteration's advantage), computed on demand.
pub struct PolicyCache<'e> {
    eval: &'e dyn Evaluator,
    advantage: Model,
    opts: PolicyOptions,
    state_dim: usize,
    action_dim: usize,
    /// The actions computed so far.
    states: StateActions,
    /// States sent to the policy so far.
    pub queries: usize,
    /// Seconds spent in policy queries (and their polish) so far.
    pub seconds: f64,
    /// The value each new action is polished on and the passes (`train_lookahead`).
    polish: Option<(Model, usize)>,
}

impl<'e> PolicyCache<'e> {
    /// An empty cache of the greedy policy of `advantage` on `eval`.
    pub fn new(
        eval: &'e dyn Evaluator,
        advantage: Model,
        opts: PolicyOptions,
        state_dim: usize,
        action_dim: usize,
    ) -> Self {
        PolicyCache {
            eval,
            advantage,
            opts,
            state_dim,
            action_dim,
            states: StateActions::default(),
            queries: 0,
            seconds: 0.0,
            polish: None,
        }
    }

    /// The policy (its advantage model) and its TTGO options, and whether new actions
    /// are polished.
    pub fn policy(&self) -> (&Model, &PolicyOptions, bool) {
        (&self.advantage, &self.opts, self.polish.is_some())
    }

    /// This cache with each new action polished by `passes` coordinate passes on the
    /// exact one-step value on `value` ([`Evaluator::polish`]); 0 passes: unchanged.
    pub fn with_polish(mut self, value: Model, passes: usize) -> Self {
        self.polish = (passes > 0).then_some((value, passes));
        self
    }

    /// The actions of the grid states `idx` (`N x state_dim` indices) whose values are
    /// `points` (`N x state_dim`), into `out` (`N x action_dim`). States not seen before go
    /// to the policy in one batch, in order of first appearance. O(N d) lookups plus the
    /// new queries.
    pub fn actions(&mut self, idx: &[u32], points: &[f64], out: &mut Vec<f64>) -> Result<(), String> {
        let (eval, advantage, opts, polish) = (self.eval, &self.advantage, &self.opts, &self.polish);
        let mut secs = 0.0;
        let new = self
            .states
            .get(self.state_dim, self.action_dim, idx, points, out, |s, a| {
                let t0 = Instant::now();
                let got = eval.policy(advantage, opts, s, a).and_then(|()| match polish {
                    Some((value, passes)) => eval.polish(value, *passes, s, a),
                    None => Ok(()),
                });
                secs = t0.elapsed().as_secs_f64();
                got
            })?;
        if new > 0 {
            self.queries += new;
            self.seconds += secs;
            tracing::trace!(new, cached = self.states.len(), seconds = secs, "policy queries");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dispatch::InProcess;
    use std::collections::BTreeMap;
    use tt::{Grid, TensorTrain, TtFunction};

    /// A rank-1 TT on `grids` whose every core is a bowl centred per variable.
    fn bowl(grids: Vec<Grid>) -> TtFunction {
        let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
        let mut tt = TensorTrain::constant(&sizes, 1.0).unwrap();
        for (k, c) in tt.cores_mut().iter_mut().enumerate() {
            let n = c.data.len() as f64;
            for (i, x) in c.data.iter_mut().enumerate() {
                let t = i as f64 / n - 0.3 - 0.07 * k as f64;
                *x = 1.0 + 4.0 * t * t;
            }
        }
        TtFunction::with_interp(tt, grids, tt::Interp::Linear).unwrap()
    }

    /// With a polish, each new grid state's action is TTGO's polished on V: never worse
    /// in the exact backup, here better for some state, and cached like any other.
    #[test]
    fn polished_actions_are_no_worse_in_the_backup_and_cached() {
        let params = BTreeMap::from([("actuators".to_string(), "3".to_string())]);
        let sys = worker::systems::build_system("hard-move", &params).unwrap();
        let (ds, da) = (sys.state_dim(), sys.action_dim());
        let sg = sys.state_grids();
        let all: Vec<Grid> = sg.iter().cloned().chain(sys.action_grids()).collect();
        let (adv, value) = (bowl(all), bowl(sg.clone()));
        let eval = InProcess::new(sys.as_ref());
        let opts = PolicyOptions {
            beam: 2,
            box_guard: false,
            refine_passes: 0,
            round_tol: 0.0,
            refine_window: 0,
        };
        let idx: Vec<u32> = (0..8u32 * ds as u32).map(|k| (k * 5 + k / 4) % 16).collect();
        let mut pts = Vec::new();
        crate::ttpi::index_to_points(&idx, &sg, &mut pts);
        let (mut plain, mut polished) = (Vec::new(), Vec::new());
        PolicyCache::new(&eval, Model::new(adv.clone()), opts, ds, da)
            .actions(&idx, &pts, &mut plain)
            .unwrap();
        let mut cache =
            PolicyCache::new(&eval, Model::new(adv), opts, ds, da).with_polish(Model::new(value.clone()), 1);
        cache.actions(&idx, &pts, &mut polished).unwrap();
        let queries = cache.queries;
        let mut again = Vec::new();
        cache.actions(&idx, &pts, &mut again).unwrap();
        assert_eq!((cache.queries, &again), (queries, &polished), "not cached");
        let q = |a: &[f64]| {
            let mut out = vec![0.0; pts.len() / ds];
            worker::kernels::backup(sys.as_ref(), &value, &pts, a, &mut out);
            out
        };
        let (q0, q1) = (q(&plain), q(&polished));
        assert!(q0.iter().zip(&q1).all(|(a, b)| b >= a), "{q0:?} vs {q1:?}");
        assert!(
            q0.iter().zip(&q1).any(|(a, b)| b > a),
            "the polish changed nothing"
        );
    }
}
