//! # coordinator: the TTPI driver
//!
//! Policy iteration (paper Algorithm 2) on top of the `tt` cross approximation and the
//! `worker` kernels, with in-process dispatch; checkpoints and the `ttpi` CLI.
