//! # coordinator: the TTPI driver
//!
//! Policy iteration (paper Algorithm 2) on top of the `tt` cross approximation and the
//! `worker` kernels, with in-process dispatch (rayon), checkpoints and the `ttpi` CLI.
//! - [`config`]: hyperparameters, each a documented key.
//! - [`ttpi`]: the policy-iteration loop.
//! - [`policy`]: the greedy policy by batched TTGO on the advantage TT.
//! - [`policy_file`]: the versioned policy / checkpoint file.

pub mod config;
pub mod policy;
pub mod policy_file;
pub mod ttpi;
