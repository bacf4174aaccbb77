//! The versioned policy file: system, parameters, hyperparameters, the value and advantage
//! TTs with their grids, and the training history. Also used as the checkpoint format
//! (with the cross pivots, so a resumed run warm-starts exactly where it stopped).
//!
//! The file holds only what the result depends on, so the same training gives a
//! byte-identical file: wall-clock times (`seconds_*` of each iteration record) are
//! written as 0, and the thread count (an execution setting that does not change any
//! value) as 0 ("all cores"). The times live in the run report next to the file
//! ([`crate::run::RunReport`]).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::TtpiConfig;
use crate::ttpi::TrainState;

/// Format name written in every policy file.
pub const POLICY_FORMAT: &str = "ttpi-policy";
/// Current policy file version.
pub const POLICY_VERSION: u32 = 1;

/// A trained (or partly trained) policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyFile {
    pub format: String,
    pub version: u32,
    pub system: String,
    /// System parameters as given (`key=value`), resolved again on load.
    pub params: BTreeMap<String, String>,
    pub config: TtpiConfig,
    pub state: TrainState,
}

impl PolicyFile {
    /// This file without its run-dependent parts: iteration timings and policy query
    /// counts zeroed (how many TTGO queries ran depends on where: a worker running value
    /// crosses as cross jobs keeps a cache of its own) and `threads` set to 0; the run's
    /// report keeps them. O(iterations) plus a copy of the state.
    pub fn canonical(&self) -> PolicyFile {
        let mut f = self.clone();
        f.config.threads = 0;
        for r in &mut f.state.history {
            r.policy_queries = 0;
            r.seconds_value = 0.0;
            r.seconds_advantage = 0.0;
            r.seconds_policy = 0.0;
            r.seconds_dynamics = 0.0;
        }
        f
    }

    /// Writes the [`canonical`](Self::canonical) file atomically (temporary file, then
    /// rename), so an interrupted write never destroys the previous checkpoint.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let text = serde_json::to_vec(&self.canonical()).map_err(|e| format!("encoding policy: {e}"))?;
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, &text).map_err(|e| format!("writing {}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, path)
            .map_err(|e| format!("renaming {} to {}: {e}", tmp.display(), path.display()))
    }

    /// Reads and validates a policy file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        let f: PolicyFile = serde_json::from_slice(&bytes)
            .map_err(|e| format!("{} is not a ttpi policy file ({e})", path.display()))?;
        if f.format != POLICY_FORMAT {
            return Err(format!(
                "{}: format '{}' is not '{POLICY_FORMAT}'",
                path.display(),
                f.format
            ));
        }
        if f.version != POLICY_VERSION {
            return Err(format!(
                "{}: policy file version {} is not supported (this build reads version {POLICY_VERSION})",
                path.display(),
                f.version
            ));
        }
        f.state
            .value
            .validate()
            .map_err(|e| format!("{}: value function: {e}", path.display()))?;
        f.state
            .advantage
            .validate()
            .map_err(|e| format!("{}: advantage function: {e}", path.display()))?;
        Ok(f)
    }
}
