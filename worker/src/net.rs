//! The zenoh session configuration shared by `ttpi-worker`, `ttpi train --workers zenoh`,
//! `ttpi sweep` and `ttpi serve`: a JSON5 file if given, then the command-line endpoints.
//!
//! Multicast scouting is off unless asked for: with it on, unrelated processes on one
//! network (parallel tests on one machine above all) find and join each other. Peers
//! then meet only through the endpoints they are given (`listen` / `connect`), and a
//! router, when there is one, is just another endpoint to connect to.

use std::path::Path;

/// Network options of a ttpi process (flattened into each command's arguments).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct NetArgs {
    /// Endpoint to connect to, e.g. `tcp/10.0.0.5:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh mode: peer (default: local runs, direct links), client (through a router)
    /// or router (this process routes for the others).
    #[arg(long, value_name = "MODE")]
    pub mode: Option<String>,
    /// Turn multicast scouting on (off by default).
    #[arg(long)]
    pub multicast_scouting: bool,
}

fn json_list(v: &[String]) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "[]".into())
}

impl NetArgs {
    /// The session configuration: `file` (JSON5) or zenoh's defaults, then multicast
    /// scouting off (unless `--multicast-scouting`), `--mode`, and the endpoints given on
    /// the command line. Without a file, `default_listen` applies when no `--listen` is
    /// given, and `default_connect` when no endpoint at all is (a worker connects to a
    /// local coordinator, the coordinator listens for it). Errors name the bad key or
    /// file. O(config size).
    pub fn config(
        &self,
        file: Option<&Path>,
        default_listen: &[&str],
        default_connect: &[&str],
    ) -> Result<zenoh::Config, String> {
        let mut c = match file {
            Some(p) => {
                zenoh::Config::from_file(p).map_err(|e| format!("zenoh config {}: {e}", p.display()))?
            }
            None => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| format!("zenoh config key {k} = {v}: {e}"))
        };
        set(
            &mut c,
            "scouting/multicast/enabled",
            if self.multicast_scouting { "true" } else { "false" },
        )?;
        if let Some(m) = &self.mode {
            if !matches!(m.as_str(), "peer" | "client" | "router") {
                return Err(format!("--mode {m:?}: expected peer, client or router"));
            }
            set(&mut c, "mode", &format!("{m:?}"))?;
        }
        let own = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let (listen, connect) = match file {
            Some(_) => (self.listen.clone(), self.connect.clone()),
            None if self.listen.is_empty() && self.connect.is_empty() => {
                (own(default_listen), own(default_connect))
            }
            None if self.listen.is_empty() => (own(default_listen), self.connect.clone()),
            None => (self.listen.clone(), self.connect.clone()),
        };
        // Without a file the lists are always written: zenoh's own peer default would
        // listen on every interface.
        if file.is_none() || !listen.is_empty() {
            set(&mut c, "listen/endpoints", &json_list(&listen))?;
        }
        if file.is_none() || !connect.is_empty() {
            set(&mut c, "connect/endpoints", &json_list(&connect))?;
        }
        Ok(c)
    }
}

/// Opens a session, bounded by `timeout` (a misconfigured endpoint otherwise hangs).
pub async fn open(config: zenoh::Config, timeout: std::time::Duration) -> Result<zenoh::Session, String> {
    match tokio::time::timeout(timeout, zenoh::open(config)).await {
        Ok(Ok(s)) => Ok(s),
        Ok(Err(e)) => Err(format!("cannot open the zenoh session: {e}")),
        Err(_) => Err(format!("opening the zenoh session took over {timeout:?}")),
    }
}
