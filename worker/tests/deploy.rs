//! Every zenoh configuration under `deploy/` loads with zenoh's own parser, keeps
//! multicast scouting off, and has the mode its name promises; the compose file and the
//! systemd units name only configs that exist; every hard-move size the deploy files and
//! READMEs show builds.

#![cfg(feature = "serve")]

use std::path::{Path, PathBuf};

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

fn json5_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            json5_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "json5") {
            out.push(p);
        }
    }
}

#[test]
fn every_deploy_config_loads() {
    let mut files = Vec::new();
    json5_files(&deploy(), &mut files);
    files.sort();
    assert!(files.len() >= 7, "expected the deploy configs, found {files:?}");
    for f in &files {
        let c = zenoh::Config::from_file(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let name = f.file_name().unwrap().to_str().unwrap();
        assert_eq!(
            c.get_json("scouting/multicast/enabled").unwrap(),
            "false",
            "{name}: multicast scouting must be off"
        );
        let mode = c.get_json("mode").unwrap();
        let want = if name.contains("router") {
            "\"router\""
        } else if name.contains("peer") {
            "\"peer\""
        } else {
            "\"client\""
        };
        assert_eq!(mode, want, "{name}");
        // The same text through the string parser (what an embedding program would use).
        zenoh::Config::from_json5(&std::fs::read_to_string(f).unwrap()).unwrap();
        // What this build can do: everything but the TLS example, which needs the tls
        // feature and is refused at startup without it.
        let supported = worker::net::check_supported(&c);
        if f.to_str().unwrap().contains("/tls/") && !cfg!(feature = "tls") {
            let e = supported.expect_err(name);
            assert!(e.contains("TLS is not compiled"), "{name}: {e}");
        } else {
            supported.unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }
}

#[test]
fn the_password_recipe_pairs_a_router_and_a_client() {
    let r = zenoh::Config::from_file(deploy().join("zenoh/router-password.json5")).unwrap();
    assert!(r
        .get_json("transport/auth/usrpwd/dictionary_file")
        .unwrap()
        .contains("credentials"));
    let c = zenoh::Config::from_file(deploy().join("zenoh/client-password.json5")).unwrap();
    assert_eq!(c.get_json("transport/auth/usrpwd/user").unwrap(), "\"worker\"");
    assert_eq!(
        c.get_json("transport/auth/usrpwd/password").unwrap(),
        "\"change-me-worker\""
    );
}

#[test]
fn the_tls_example_has_certificates_and_credentials() {
    let c = zenoh::Config::from_file(deploy().join("tls/router-tls.json5")).unwrap();
    assert!(c.get_json("listen/endpoints").unwrap().contains("tls/"));
    assert!(c
        .get_json("transport/link/tls/listen_certificate")
        .unwrap()
        .contains(".pem"));
    assert!(c
        .get_json("transport/auth/usrpwd/dictionary_file")
        .unwrap()
        .contains("credentials"));
    let c = zenoh::Config::from_file(deploy().join("tls/client-tls.json5")).unwrap();
    assert!(c.get_json("connect/endpoints").unwrap().contains("tls/"));
    assert_eq!(c.get_json("transport/auth/usrpwd/user").unwrap(), "\"worker\"");
    let creds = std::fs::read_to_string(deploy().join("tls/credentials.txt")).unwrap();
    assert!(
        creds.lines().any(|l| l == "worker:change-me-worker"),
        "the client's account is listed"
    );
}

#[test]
fn compose_and_units_name_existing_configs() {
    let d = deploy();
    let mut texts = vec![std::fs::read_to_string(d.join("docker-compose.yml")).unwrap()];
    for e in std::fs::read_dir(d.join("systemd")).unwrap() {
        texts.push(std::fs::read_to_string(e.unwrap().path()).unwrap());
    }
    let mut named = 0;
    for t in &texts {
        for word in t.split(|c: char| c.is_whitespace() || "\"',:[]".contains(c)) {
            if let Some(name) = word.trim_end_matches('.').strip_prefix("/etc/ttpi/zenoh/") {
                assert!(
                    d.join("zenoh").join(name).exists(),
                    "{word} is not in deploy/zenoh"
                );
                named += 1;
            }
        }
    }
    assert!(named >= 5, "only {named} config references found");
}

/// Each `actuators=...` value in the deploy files and both READMEs (a `--set` or a sweep's
/// `--grid` list) is a hard-move that builds: the examples once swept `actuators=2`, which
/// the system refuses as degenerate, so that job of the example sweep failed.
#[test]
fn documented_hard_move_sizes_build() {
    let d = deploy();
    let mut texts = vec![
        std::fs::read_to_string(d.join("docker-compose.yml")).unwrap(),
        std::fs::read_to_string(d.join("README.md")).unwrap(),
        std::fs::read_to_string(d.join("../README.md")).unwrap(),
    ];
    for e in std::fs::read_dir(d.join("systemd")).unwrap() {
        texts.push(std::fs::read_to_string(e.unwrap().path()).unwrap());
    }
    let mut checked = 0;
    for t in &texts {
        for (at, _) in t.match_indices("actuators=") {
            let list: String = t[at + "actuators=".len()..]
                .chars()
                .take_while(|c| c.is_ascii_digit() || *c == ',')
                .collect();
            for v in list.split(',').filter(|v| !v.is_empty()) {
                let params = [("actuators".to_string(), v.to_string())].into_iter().collect();
                if let Err(e) = worker::systems::build_system("hard-move", &params) {
                    panic!("actuators={v} (in '{}'): {e}", &t[at..(at + 40).min(t.len())]);
                }
                checked += 1;
            }
        }
    }
    assert!(checked >= 10, "only {checked} sizes found");
}
