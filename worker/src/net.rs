//! The zenoh session configuration shared by `ttpi-worker`, `ttpi train --workers zenoh`,
//! `ttpi sweep` and `ttpi serve`: a JSON5 file if given, then the command-line endpoints.
//!
//! Multicast scouting is off unless asked for: with it on, unrelated processes on one
//! network (parallel tests on one machine above all) find and join each other. Peers
//! then meet only through the endpoints they are given (`listen` / `connect`), and a
//! router, when there is one, is just another endpoint to connect to.
//!
//! A configuration that asks for what this binary cannot do is refused before the
//! session opens ([`check_supported`]): zenoh itself silently ignores sections whose
//! feature is not compiled in (an authentication section that then authenticates
//! nobody) and retries endpoints of a transport it lacks forever.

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
    /// Link lease in seconds: a peer silent this long is dropped (its liveliness ends and
    /// its batches are re-dispatched). Default: zenoh's 10 s, or the config file's; on a
    /// LAN 3 s, over a WAN 10-30 s (see deploy/README.md).
    #[arg(long, value_name = "SECONDS")]
    pub lease: Option<f64>,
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
        if let Some(l) = self.lease {
            if !(l.is_finite() && (0.1..=3600.0).contains(&l)) {
                return Err(format!("--lease {l}: expected 0.1 to 3600 seconds"));
            }
            set(
                &mut c,
                "transport/link/tx/lease",
                &((l * 1000.0).round() as u64).to_string(),
            )?;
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
        check_supported(&c).map_err(|e| match file {
            Some(p) => format!("zenoh config {}: {e}", p.display()),
            None => e,
        })?;
        Ok(c)
    }
}

/// The zenoh transports compiled into this binary.
pub fn transports() -> &'static [&'static str] {
    if cfg!(feature = "tls") {
        &["tcp", "tls"]
    } else {
        &["tcp"]
    }
}

/// The security features compiled into this binary, as an operator would name them.
pub fn security_features() -> Vec<&'static str> {
    let mut f = vec![
        "user/password authentication (transport/auth/usrpwd)",
        "access control (access_control)",
    ];
    if cfg!(feature = "tls") {
        f.push("TLS with certificates (tls/ endpoints, transport/link/tls)");
    }
    f
}

const TLS_HINT: &str =
    "TLS is not compiled into this binary: build with --features coordinator/tls,worker/tls";

/// Refuses a configuration that asks for a transport or a security feature this binary
/// does not have: endpoints and `transport/link/protocols` of another transport; TLS
/// settings or ACL subjects by certificate name without TLS; public-key authentication;
/// compression; plugins. One line naming the key. O(config size).
pub fn check_supported(c: &zenoh::Config) -> Result<(), String> {
    let get = |k: &str| -> serde_json::Value {
        c.get_json(k)
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok())
            .unwrap_or(serde_json::Value::Null)
    };
    let have = transports();
    let refuse_transport = |key: &str, what: &str, proto: &str| -> Result<(), String> {
        if have.contains(&proto) {
            return Ok(());
        }
        let hint = if proto == "tls" && !cfg!(feature = "tls") {
            format!("; {TLS_HINT}")
        } else {
            String::new()
        };
        Err(format!(
            "{key}: {what} needs the {proto:?} transport, which this binary does not have (it has {}){hint}",
            have.join(", ")
        ))
    };
    for key in ["listen/endpoints", "connect/endpoints"] {
        let mut eps = Vec::new();
        strings(&get(key), &mut eps);
        for e in eps {
            let proto = e.split('/').next().unwrap_or_default();
            refuse_transport(key, &format!("endpoint {e}"), proto)?;
        }
    }
    let mut protocols = Vec::new();
    strings(&get("transport/link/protocols"), &mut protocols);
    for p in protocols {
        refuse_transport("transport/link/protocols", "the list", &p)?;
    }
    let set = |v: &serde_json::Value| !v.is_null();
    if !cfg!(feature = "tls") {
        for f in [
            "root_ca_certificate",
            "listen_private_key",
            "listen_certificate",
            "enable_mtls",
            "connect_private_key",
            "connect_certificate",
            "verify_name_on_connect",
        ] {
            if set(&get(&format!("transport/link/tls/{f}"))) {
                return Err(format!("transport/link/tls/{f} is set, but {TLS_HINT}"));
            }
        }
        if let serde_json::Value::Array(subjects) = get("access_control/subjects") {
            if subjects.iter().any(|s| set(&s["cert_common_names"])) {
                return Err(format!(
                    "access_control/subjects names certificate common names, but {TLS_HINT}"
                ));
            }
        }
    }
    for f in [
        "public_key_pem",
        "private_key_pem",
        "public_key_file",
        "private_key_file",
        "key_size",
        "known_keys_file",
    ] {
        if set(&get(&format!("transport/auth/pubkey/{f}"))) {
            return Err(format!(
                "transport/auth/pubkey/{f} is set, but public-key authentication is not compiled into this binary (use transport/auth/usrpwd, or TLS certificates)"
            ));
        }
    }
    for k in [
        "transport/unicast/compression/enabled",
        "transport/multicast/compression/enabled",
    ] {
        if get(k) == serde_json::Value::Bool(true) {
            return Err(format!(
                "{k} is true, but compression is not compiled into this binary"
            ));
        }
    }
    if get("plugins_loading/enabled") == serde_json::Value::Bool(true) {
        return Err("plugins_loading/enabled is true, but this binary loads no zenoh plugins".into());
    }
    if matches!(get("plugins"), serde_json::Value::Object(m) if !m.is_empty()) {
        return Err("plugins: this binary loads no zenoh plugins (run them in a zenohd router)".into());
    }
    Ok(())
}

/// Every string inside `v` (a list, or a per-mode map of lists).
fn strings(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Array(a) => a.iter().for_each(|x| strings(x, out)),
        serde_json::Value::Object(m) => m.values().for_each(|x| strings(x, out)),
        _ => {}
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lease_and_endpoints_go_into_the_config() {
        let a = NetArgs {
            lease: Some(3.0),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..NetArgs::default()
        };
        let c = a.config(None, &[], &[]).unwrap();
        assert_eq!(c.get_json("transport/link/tx/lease").unwrap(), "3000");
        assert!(c
            .get_json("connect/endpoints")
            .unwrap()
            .contains("tcp/127.0.0.1:7447"));
        for bad in [0.0, -1.0, f64::NAN, 1e9] {
            let a = NetArgs {
                lease: Some(bad),
                ..NetArgs::default()
            };
            assert!(a.config(None, &[], &[]).unwrap_err().contains("--lease"), "{bad}");
        }
        // A transport this binary lacks, on the command line: refused, named.
        let a = NetArgs {
            connect: vec!["quic/127.0.0.1:7447".into()],
            ..NetArgs::default()
        };
        let e = a.config(None, &[], &[]).unwrap_err();
        assert!(e.contains("connect/endpoints") && e.contains("\"quic\""), "{e}");
    }
}
