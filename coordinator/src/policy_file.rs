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
use crate::ttpi::{IterationRecord, StopReason, TrainState};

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
            canonical_record(r);
        }
        f
    }

    /// Writes the [`canonical`](Self::canonical) file atomically (temporary file, then
    /// rename), so an interrupted write never destroys the previous checkpoint.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        Self::save_state(&self.system, &self.params, &self.config, &self.state, path)
    }

    /// [`save`](Self::save) of the file these parts make, without building it: the state
    /// is serialized in place (no copy of its TTs), streamed to the temporary file. The
    /// bytes are those of the canonical [`PolicyFile`] (tested). O(file size).
    pub fn save_state(
        system: &str,
        params: &BTreeMap<String, String>,
        config: &TtpiConfig,
        state: &TrainState,
        path: &Path,
    ) -> Result<(), String> {
        let tmp = path.with_extension("tmp");
        let file = std::fs::File::create(&tmp).map_err(|e| format!("writing {}: {e}", tmp.display()))?;
        let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
        serde_json::to_writer(&mut w, &FileView::new(system, params, config, state))
            .map_err(|e| format!("writing {}: {e}", tmp.display()))?;
        use std::io::Write as _;
        w.flush().map_err(|e| format!("writing {}: {e}", tmp.display()))?;
        drop(w);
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

/// The canonical [`PolicyFile`] by reference: the same fields in the same order (so the
/// same JSON), with the run-dependent parts zeroed in copies of the small ones.
#[derive(Serialize)]
struct FileView<'a> {
    format: &'a str,
    version: u32,
    system: &'a str,
    params: &'a BTreeMap<String, String>,
    config: TtpiConfig,
    state: StateView<'a>,
}

/// [`TrainState`] by reference, its history canonical.
#[derive(Serialize)]
struct StateView<'a> {
    value: &'a tt::TtFunction,
    advantage: &'a tt::TtFunction,
    value_pivots: &'a Option<tt::cross::Pivots>,
    advantage_pivots: &'a Option<tt::cross::Pivots>,
    history: Vec<IterationRecord>,
    stop: &'a Option<StopReason>,
}

impl<'a> FileView<'a> {
    fn new(
        system: &'a str,
        params: &'a BTreeMap<String, String>,
        config: &TtpiConfig,
        state: &'a TrainState,
    ) -> Self {
        let mut config = config.clone();
        config.threads = 0;
        let mut history = state.history.clone();
        for r in &mut history {
            canonical_record(r);
        }
        FileView {
            format: POLICY_FORMAT,
            version: POLICY_VERSION,
            system,
            params,
            config,
            state: StateView {
                value: &state.value,
                advantage: &state.advantage,
                value_pivots: &state.value_pivots,
                advantage_pivots: &state.advantage_pivots,
                history,
                stop: &state.stop,
            },
        }
    }
}

/// An iteration record without its run-dependent parts (see [`PolicyFile::canonical`]).
fn canonical_record(r: &mut IterationRecord) {
    r.policy_queries = 0;
    r.seconds_value = 0.0;
    r.seconds_advantage = 0.0;
    r.seconds_policy = 0.0;
    r.seconds_dynamics = 0.0;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_streamed_file_is_the_canonical_file() {
        let mut run = crate::run::small_test_run(1);
        let (mut st, _) = run.train(&mut |_, _, _| Ok(())).unwrap();
        st.history[0].seconds_value = 1.5;
        st.history[0].policy_queries = 7;
        let f = PolicyFile {
            format: POLICY_FORMAT.into(),
            version: POLICY_VERSION,
            system: run.system.clone(),
            params: run.params.clone(),
            config: run.cfg.clone(),
            state: st.clone(),
        };
        let dir = std::env::temp_dir().join(format!("ttpi-policy-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.json");
        f.save(&path).unwrap();
        let written = std::fs::read(&path).unwrap();
        assert_eq!(written, serde_json::to_vec(&f.canonical()).unwrap());
        assert_ne!(
            written,
            serde_json::to_vec(&f).unwrap(),
            "the run-dependent parts are zeroed"
        );
        assert_eq!(PolicyFile::load(&path).unwrap(), f.canonical());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
