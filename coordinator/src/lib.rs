//! # coordinator: the TTPI driver
//!
//! Policy iteration (paper Algorithm 2) on top of the `tt` cross approximation and the
//! `worker` kernels, with in-process dispatch (rayon), checkpoints and the `ttpi` CLI.
//! - [`config`]: hyperparameters, each a documented key.
//! - [`ttpi`]: the policy-iteration loop.
//! - [`stochastic`]: the policy-iteration loop on the expectation over a noise model.
//! - [`dispatch`]: where kernels run ([`dispatch::Evaluator`]; in process by default).
//! - [`policy`]: the greedy policy (re-exported from `worker`, where the kernels live).
//! - [`policy_cache`]: grid-state actions of a fixed policy, computed once per iteration.
//! - [`policy_file`]: the versioned policy / checkpoint file.
//! - [`checkpoint`]: when a run writes its checkpoint (an interval, and on SIGINT / SIGTERM).
//! - [`run`]: one training run (fresh or resumed) with its report, and evaluation.
//! - [`bench`]: the benchmark cases of `ttpi bench`; [`noise_bench`]: its `--stochastic`
//!   comparison of the deterministic and stochastic policies under the same noise.
//! - [`plot_cmd`]: the figures of `ttpi plot`.
//! - [`app`] (feature `cluster`, default): the `ttpi` command line, [`app::main_with`]
//!   for a program that adds its own systems.
//! - [`cluster`] (feature `cluster`, default): remote `ttpi-worker`s over zenoh;
//!   [`sweep`]: parameter sweeps; [`cluster::serve`]: serving a policy over zenoh.

#[cfg(feature = "cluster")]
pub mod app;
pub mod bench;
pub mod checkpoint;
#[cfg(feature = "cluster")]
pub mod cluster;
pub mod config;
pub mod dispatch;
pub mod noise_bench;
pub mod plot_cmd;
/// The greedy policy, defined next to the kernels that use it.
pub mod policy {
    pub use worker::policy::*;
}
pub mod policy_cache;
pub mod policy_file;
pub mod run;
pub mod stochastic;
pub mod sweep;
pub mod ttpi;
