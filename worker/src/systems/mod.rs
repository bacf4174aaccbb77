//! The benchmark systems of SYSTEMS.md and the registry that builds them by name.
//!
//! Each system lives in its own file and exposes two functions: `specs()` (its `--set`
//! keys with defaults and help) and `build(&Params)` (the system, after range checks).
//! [`registry`] lists them; [`build_system`] resolves `key=value` strings and builds one.

use std::collections::BTreeMap;

use crate::system::{ParamSpec, Params, System, SystemError};

pub mod catch_point;
pub mod hard_move;

/// One registered system: its name, a one-line summary, its parameters and its builder.
#[derive(Clone, Copy)]
pub struct SystemInfo {
    /// Registry name (`--system NAME`).
    pub name: &'static str,
    /// One line for `ttpi systems`.
    pub summary: &'static str,
    /// The system's `--set` keys with defaults and help.
    pub specs: fn() -> Vec<ParamSpec>,
    /// Builds the system from resolved parameters (range checks happen here).
    pub build: fn(&Params) -> Result<Box<dyn System>, SystemError>,
}

/// Every built-in system, in a fixed order. Cost: O(number of systems).
pub fn registry() -> Vec<SystemInfo> {
    vec![
        SystemInfo {
            name: "hard-move",
            summary: "point agent reaching the origin with n switched actuators (4 states, 2n actions)",
            specs: hard_move::specs,
            build: hard_move::build,
        },
        SystemInfo {
            name: "catch-point",
            summary: "inertial point agent that moves or stops to catch a target (4 states, 2 actions)",
            specs: catch_point::specs,
            build: catch_point::build,
        },
    ]
}

/// Builds the system `name` from `key=value` strings. Unknown names, unknown keys, bad
/// values and out-of-range values give a one-line [`SystemError`]. Cost: O(parameters).
pub fn build_system(name: &str, given: &BTreeMap<String, String>) -> Result<Box<dyn System>, SystemError> {
    let reg = registry();
    let Some(info) = reg.iter().find(|s| s.name == name) else {
        let known: Vec<&str> = reg.iter().map(|s| s.name).collect();
        return Err(SystemError(format!(
            "unknown system '{name}' (known: {})",
            known.join(", ")
        )));
    };
    let params = Params::resolve(&(info.specs)(), given)
        .map_err(|e| SystemError(format!("system '{name}': {}", e.0)))?;
    (info.build)(&params).map_err(|e| SystemError(format!("system '{name}': {}", e.0)))
}

/// Reads an integer node-count parameter and checks it (shared by the system files).
pub(crate) fn nodes_param(p: &Params, key: &str) -> Result<usize, SystemError> {
    let v = p.int(key);
    crate::system::check_int_range(key, v, 2, 100_000)?;
    Ok(v as usize)
}
