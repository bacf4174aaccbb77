//! One-step lookahead polish: improves a proposed action by coordinate search on the
//! exact one-step value `Q(s, a) = R(s, a) + gamma V(f(s, a))`.
//!
//! The greedy policy is argmax_a Q(s, a). TTGO finds it on the advantage TT A, which is a
//! cross approximation of Q - V(s) to a tolerance relative to max |A| over the whole grid;
//! where the action's effect on Q is smaller than that error, A's argmax can be a poor
//! action. Measured on pushing (1000 episodes, 99.3 % success): the 7 failed episodes all
//! stalled with v_n = 0 (the pusher slides along a face without pushing), while exact
//! lookahead over all 10^4 grid actions with the same V solved every one of them. Exact
//! lookahead over the full action grid costs prod(n_i) evaluations per state; this
//! polish costs sum(n_i) per pass: for each action variable in turn, every node of its
//! grid with the other variables fixed, keeping a strictly better action (ties keep the
//! current one, so the result is deterministic).
//!
//! Cost per state and pass: sum(n_i) system steps and V evaluations, O(sum(n_i) (step +
//! d r^2)); buffers are allocated once per batch.

use std::sync::Arc;

use tt::split_eval::SplitEval;
use tt::{Grid, TtFunction};

use crate::held::Held;
use crate::kernels::{q_at_state, QBuffers};
use crate::system::System;
use crate::value_eval::ValueEval;

/// The polish: the value function and the action grids.
#[derive(Clone, Debug)]
pub struct Lookahead {
    value: TtFunction,
    /// V's tables where the kernels use them ([`crate::value_eval`]): the same values.
    tables: Option<Arc<SplitEval>>,
    nodes: Vec<Vec<f64>>,
    passes: usize,
    /// Steps each trial action is held for ([`crate::held::Held`]): the model V was
    /// trained on. 1 = one step.
    hold: usize,
    /// Starting actions tried before the coordinate search (`n x da`, row-major); empty
    /// = start from the proposal alone.
    starts: Vec<f64>,
}

/// Reusable buffers of [`Lookahead::polish`]: the trial actions and the Q kernel's.
#[derive(Default)]
struct Buffers {
    actions: Vec<f64>,
    q: QBuffers,
}

impl Lookahead {
    /// A polish of `passes` coordinate passes with the value `value` (over the state
    /// variables) and the action grids `action_grids`. O(sum n_i).
    pub fn new(value: TtFunction, action_grids: &[Grid], passes: usize) -> Self {
        Lookahead {
            tables: ValueEval::new(&value).tables(),
            value,
            nodes: action_grids.iter().map(Grid::nodes).collect(),
            passes,
            hold: 1,
            starts: Vec::new(),
        }
    }

    /// This polish starting from the best of the proposal and every row of `table`
    /// (`n x da`, row-major, e.g. [`crate::kernels::action_table`]): a global search on a
    /// coarse table before the local one, for when the proposal is in the wrong basin
    /// (measured on pivoting, 100 episodes: TTGO then one coordinate pass 96-100 % by
    /// evaluation seed, with the max backup's own 5^3 table first 100 %). Cost per state:
    /// `n` more trials.
    pub fn with_starts(mut self, table: Vec<f64>) -> Self {
        self.starts = table;
        self
    }

    /// This polish on the `hold`-step model: `Q(s, a) = R_m(s, a) + gamma^m V(f^m(s, a))`
    /// with the action held for `m = hold` steps, for a V trained with `action_hold = m`.
    /// Cost per trial: `m` steps instead of one.
    pub fn with_hold(mut self, hold: usize) -> Self {
        self.hold = hold.max(1);
        self
    }

    /// Improves `actions` (N x da, row-major) for `states` (N x ds) in place.
    /// Cost: at most `passes * sum(n_i)` steps and V evaluations per state.
    pub fn polish(&self, sys: &dyn System, states: &[f64], actions: &mut [f64]) {
        use rayon::prelude::*;
        let (ds, da) = (sys.state_dim(), sys.action_dim());
        const CHUNK: usize = 64;
        actions.par_chunks_mut(CHUNK * da).enumerate().for_each(|(c, a)| {
            let m = a.len() / da;
            self.polish_serial(sys, &states[c * CHUNK * ds..(c * CHUNK + m) * ds], a);
        });
    }

    /// [`Lookahead::polish`] on this thread (each state independently, so the same
    /// result as in parallel).
    pub fn polish_serial(&self, sys: &dyn System, states: &[f64], actions: &mut [f64]) {
        let (ds, da) = (sys.state_dim(), sys.action_dim());
        let mut b = Buffers::default();
        for (s, a) in states.chunks_exact(ds).zip(actions.chunks_exact_mut(da)) {
            self.polish_one(sys, s, a, &mut b);
        }
    }

    fn polish_one(&self, sys: &dyn System, s: &[f64], a: &mut [f64], b: &mut Buffers) {
        let da = a.len();
        let mut best = self.q_values(sys, s, a, &[a[0]], 0, b)[0];
        if !self.starts.is_empty() {
            let held = Held::new(sys, self.hold);
            let q = q_at_state(&held, &self.v(), s, &self.starts, &mut b.q);
            if let Some((i, top)) = strictly_better(q, best) {
                a.copy_from_slice(&self.starts[i * da..(i + 1) * da]);
                best = top;
            }
        }
        for _ in 0..self.passes {
            let mut improved = false;
            for k in 0..da {
                let q = self.q_values(sys, s, a, &self.nodes[k], k, b);
                if let Some((i, top)) = strictly_better(q, best) {
                    a[k] = self.nodes[k][i];
                    best = top;
                    improved = true;
                }
            }
            if !improved {
                break;
            }
        }
    }

    /// Q(s, a with a_k = x) for every x of `xs` (on the held model). O(|xs| (step + V)).
    fn q_values<'b>(
        &self,
        sys: &dyn System,
        s: &[f64],
        a: &[f64],
        xs: &[f64],
        k: usize,
        b: &'b mut Buffers,
    ) -> &'b [f64] {
        b.actions.clear();
        for &x in xs {
            b.actions.extend_from_slice(a);
            let row = b.actions.len() - a.len();
            b.actions[row + k] = x;
        }
        let held = Held::new(sys, self.hold);
        q_at_state(&held, &self.v(), s, &b.actions, &mut b.q)
    }

    fn v(&self) -> ValueEval<'_> {
        ValueEval::with_tables(&self.value, self.tables.clone())
    }
}

/// The first index of the largest of `q` and its value, if it is strictly above `best`:
/// ties keep the current action, so the polish is deterministic and terminates. O(|q|).
fn strictly_better(q: &[f64], best: f64) -> Option<(usize, f64)> {
    let mut arg = None;
    let mut top = best;
    for (i, &qi) in q.iter().enumerate() {
        if qi > top {
            (arg, top) = (Some(i), qi);
        }
    }
    arg.map(|i| (i, top))
}
