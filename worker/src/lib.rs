//! # worker: the ttpi evaluation engine
//!
//! Everything that evaluates a system lives here, in one library used by both the
//! in-process path and the `ttpi-worker` binary, so a remote run computes bit-identical
//! values:
//! - [`system`]: the [`System`] trait (batched dynamics, reward, grids, evaluation protocol)
//!   and its parameters.
//! - [`spec`]: a system's description (variables, grids, dt, gamma, protocol), and
//!   [`spec::SpecSystem`], a system made of a description and its dynamics.
//! - [`external`] (feature `serve`): the system `external`, whose step another process
//!   answers over zenoh (any language; `python/` has the numpy client).
//! - [`systems`]: the benchmark systems of SYSTEMS.md and the registry by name.
//! - [`kernels`]: the batched Bellman backup and advantage evaluated by cross.
//! - [`value_eval`]: V as the kernels evaluate it (node tables where they are small).
//! - [`guard`]: keeps a policy's next state in the box where V is known.
//! - [`policy`]: the greedy policy, by batched TTGO on the advantage TT.
//! - [`rollout`]: running a policy through a system's evaluation protocol.
//! - [`state_actions`]: grid-state actions of a fixed policy, each computed once.
//! - [`service`], [`serve`], [`net`] (feature `serve`, on by default): the `ttpi-worker`
//!   request handling, its zenoh loop, and the session configuration shared with `ttpi`.

#[cfg(feature = "serve")]
pub mod external;
pub mod guard;
pub mod held;
pub mod kernels;
pub mod lookahead;
#[cfg(feature = "serve")]
pub mod net;
pub mod policy;
pub mod rollout;
#[cfg(feature = "serve")]
pub mod serve;
#[cfg(feature = "serve")]
pub mod service;
pub mod spec;
pub mod state_actions;
pub mod system;
pub mod systems;
pub mod value_eval;

pub use system::{EpisodeMonitor, EpisodeOutcome, ParamSpec, ParamValue, Params, System, SystemError};
