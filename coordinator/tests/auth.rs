//! A password-protected cluster, multi-process on loopback: a `ttpi serve --mode router`
//! whose zenoh config holds a user/password dictionary refuses a client, a worker and a
//! coordinator that bring no credentials or wrong ones, and serves and routes for those
//! that bring the right ones (the recipe of `deploy/README.md`, section 4). A config that
//! asks for what the binary lacks (a transport, public-key authentication) is refused at
//! startup with one line, never retried.
//!
//! Every process gets its own free port and multicast scouting is off.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// hard-move, 3 actuators, small grids: a training of about a second that still sends
/// some hundred batches.
const SMALL: &[&str] = &[
    "--set",
    "actuators=3",
    "--set",
    "state_nodes=16",
    "--set",
    "acc_nodes=9",
    "--set",
    "holdout=50",
    "--set",
    "value_updates=3",
    "--set",
    "value_tol=1e-3",
    "--set",
    "round_tol=1e-3",
    "--set",
    "advantage_tol=1e-3",
    "--set",
    "max_iterations=2",
];

fn ttpi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ttpi"))
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("auth").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed when dropped (a failing test leaves nothing running).
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits for `child` at most `timeout`; kills it then (and says so in the output).
fn finish(mut child: Child, timeout: Duration) -> (Output, bool) {
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return (child.wait_with_output().unwrap(), false);
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            return (child.wait_with_output().unwrap(), true);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn text(o: &Output) -> String {
    format!(
        "stdout: {} stderr: {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A client config (JSON5) connecting to `port`, with `creds` as (user, password).
fn client_config(d: &Path, name: &str, port: u16, creds: Option<(&str, &str)>) -> PathBuf {
    let auth = match creds {
        Some((u, p)) => {
            format!("transport: {{ auth: {{ usrpwd: {{ user: \"{u}\", password: \"{p}\" }} }} }},")
        }
        None => String::new(),
    };
    let text = format!(
        "{{ mode: \"client\", connect: {{ endpoints: [\"tcp/127.0.0.1:{port}\"] }},
           scouting: {{ multicast: {{ enabled: false }} }}, {auth} }}"
    );
    let p = d.join(format!("{name}.json5"));
    std::fs::write(&p, text).unwrap();
    p
}

/// The router: `ttpi serve` of a small policy, in router mode, with the accounts of
/// `dictionary` (`user:password` lines). Returns it once it serves.
fn router(d: &Path, port: u16) -> Proc {
    let dict = d.join("credentials.txt");
    std::fs::write(&dict, "worker:w-secret\ncoordinator:c-secret\nclient:q-secret\n").unwrap();
    let cfg = d.join("router.json5");
    std::fs::write(
        &cfg,
        format!(
            "{{ mode: \"router\", listen: {{ endpoints: [\"tcp/127.0.0.1:{port}\"] }},
               scouting: {{ multicast: {{ enabled: false }} }},
               transport: {{ auth: {{ usrpwd: {{ dictionary_file: \"{}\" }} }} }} }}",
            dict.display()
        ),
    )
    .unwrap();
    serve_router(d, &cfg)
}

/// `ttpi serve` of a small policy (trained in process into `d`) on key
/// `ttpi/policy/auth` with the zenoh config `cfg`. Returns it once it serves.
fn serve_router(d: &Path, cfg: &Path) -> Proc {
    let policy = d.join("policy.json");
    let o = ttpi()
        .args(["train", "hard-move"])
        .args(SMALL)
        .args(["--eval-episodes", "0", "--out", policy.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let mut srv = ttpi()
        .args(["serve", policy.to_str().unwrap(), "--key", "ttpi/policy/auth"])
        .args(["--zenoh-config", cfg.to_str().unwrap()])
        .stdout(Stdio::piped())
        // A file, not a pipe: nobody reads the router's log while it runs, and a full
        // pipe would block its logging (its tracing writes) and so the router.
        .stderr(std::fs::File::create(d.join("router.log")).unwrap())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(srv.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.starts_with("serving ttpi/policy/auth"), "{line}");
    Proc(srv)
}

fn query(config: Option<&Path>, port: u16) -> Output {
    let mut c = ttpi();
    c.args([
        "query",
        r#"{"state":[0.5,-0.3,0,0]}"#,
        "--key",
        "ttpi/policy/auth",
        "--timeout",
        "3",
    ]);
    match config {
        Some(p) => c.args(["--zenoh-config", p.to_str().unwrap()]),
        None => c.args(["--mode", "client", "--connect", &format!("tcp/127.0.0.1:{port}")]),
    };
    finish(
        c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap(),
        Duration::from_secs(60),
    )
    .0
}

fn worker(d: &Path, id: &str, config: &Path) -> (Proc, PathBuf) {
    let log = d.join(format!("{id}.log"));
    let child = ttpi()
        .args([
            "worker",
            "--id",
            id,
            "--threads",
            "1",
            "--config",
            config.to_str().unwrap(),
        ])
        .env("RUST_LOG", "info,worker=debug")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    (Proc(child), log)
}

fn train(config: &Path, out: &Path) -> Child {
    ttpi()
        .args(["train", "hard-move"])
        .args(SMALL)
        .args([
            "--eval-episodes",
            "0",
            "--workers",
            "zenoh",
            "--min-workers",
            "1",
            "--batch-size",
            "64",
            "--zenoh-config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .env("RUST_LOG", "warn,coordinator=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn a_password_router_refuses_the_wrong_credentials_and_serves_the_right_ones() {
    let d = dir("usrpwd");
    let port = free_port();
    let _router = router(&d, port);

    // Clients: none, wrong, unknown user; then the right ones.
    let none = query(None, port);
    assert!(!none.status.success(), "no credentials answered: {}", text(&none));
    assert!(
        !String::from_utf8_lossy(&none.stdout).contains("action"),
        "{}",
        text(&none)
    );
    let wrong = client_config(&d, "wrong", port, Some(("client", "guess")));
    let o = query(Some(&wrong), port);
    assert!(!o.status.success(), "a wrong password answered: {}", text(&o));
    let stranger = client_config(&d, "stranger", port, Some(("mallory", "q-secret")));
    assert!(!query(Some(&stranger), port).status.success());
    let right = client_config(&d, "client", port, Some(("client", "q-secret")));
    let o = query(Some(&right), port);
    assert!(
        o.status.success(),
        "the right credentials were refused: {}",
        text(&o)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["action"].as_array().map(Vec::len), Some(6), "{v}");

    // A coordinator without credentials, or with a wrong password, cannot open its
    // session: it exits with the error, and writes no policy.
    let anon = client_config(&d, "anon", port, None);
    let liar = client_config(&d, "liar", port, Some(("coordinator", "w-secret")));
    for (name, cfg) in [("anon", &anon), ("liar", &liar)] {
        let out = d.join(format!("{name}.json"));
        let (o, killed) = finish(train(cfg, &out), Duration::from_secs(60));
        assert!(!killed && !o.status.success(), "{name}: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("zenoh session"), "{name}: {err}");
        assert!(!out.exists(), "{name} wrote a policy");
    }

    // Workers with no and wrong credentials never join; the one with the right ones
    // does all the work of an authenticated coordinator's training.
    let (_w0, log0) = worker(&d, "anonymous", &anon);
    let bad = client_config(&d, "bad-worker", port, Some(("worker", "c-secret")));
    let (_w1, log1) = worker(&d, "wrong-password", &bad);
    let good = client_config(&d, "worker", port, Some(("worker", "w-secret")));
    let (_w2, log2) = worker(&d, "honest", &good);
    let coord = client_config(&d, "coordinator", port, Some(("coordinator", "c-secret")));
    let out = d.join("remote.json");
    let (o, killed) = finish(train(&coord, &out), Duration::from_secs(120));
    assert!(!killed && o.status.success(), "{}", text(&o));
    let log = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    let batches = |l: &str| {
        l.lines()
            .filter(|x| x.contains("batch ") && x.contains(" on "))
            .count()
    };
    assert!(
        batches(&log(&log2)) > 0,
        "the authenticated worker got no batch: {}",
        log(&log2)
    );
    for (name, p) in [("anonymous", &log0), ("wrong-password", &log1)] {
        let l = log(p);
        assert!(!l.contains("worker ready"), "{name} joined: {l}");
        assert_eq!(batches(&l), 0, "{name} evaluated batches");
        assert!(l.contains("cannot open the zenoh session"), "{name}: {l}");
    }
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("honest") && !err.contains("anonymous"), "{err}");
}

#[test]
fn a_config_asking_for_what_the_binary_lacks_is_refused_at_startup() {
    let d = dir("unsupported");
    let port = free_port();
    let cases = [
        (
            "quic",
            format!("{{ connect: {{ endpoints: [\"quic/127.0.0.1:{port}\"] }} }}"),
            "\"quic\" transport",
        ),
        (
            "pubkey",
            "{ transport: { auth: { pubkey: { key_size: 2048 } } } }".to_string(),
            "public-key authentication",
        ),
        (
            "compression",
            "{ transport: { unicast: { compression: { enabled: true } } } }".to_string(),
            "compression",
        ),
    ];
    for (name, cfg, want) in cases {
        let p = d.join(format!("{name}.json5"));
        std::fs::write(&p, cfg).unwrap();
        for args in [
            vec!["worker", "--config", p.to_str().unwrap()],
            vec!["query", "{\"state\":[0]}", "--zenoh-config", p.to_str().unwrap()],
        ] {
            let (o, killed) = finish(
                ttpi()
                    .args(&args)
                    .stdout(Stdio::piped())
                    .stderr(Stdio::piped())
                    .spawn()
                    .unwrap(),
                Duration::from_secs(30),
            );
            assert!(!killed, "{name}: {args:?} kept running instead of refusing");
            assert!(!o.status.success(), "{name}: {}", text(&o));
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(err.contains(want), "{name}: {err}");
            assert_eq!(err.trim().lines().count(), 1, "{name}: not one line: {err}");
        }
    }
    // A TLS endpoint: refused at startup without TLS in the build, accepted (it is only
    // a config) with it.
    let tls = format!("tls/127.0.0.1:{port}");
    let (o, killed) = finish(
        ttpi()
            .args(["worker", "--connect", &tls, "--mode", "client"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
        Duration::from_secs(10),
    );
    if cfg!(feature = "tls") {
        assert!(killed, "a TLS endpoint was refused by a TLS build: {}", text(&o));
    } else {
        assert!(!killed && !o.status.success(), "{}", text(&o));
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("TLS is not compiled"),
            "{}",
            text(&o)
        );
    }
}

/// Makes a CA and a certificate for each of `names` (key `<n>-key.pem`, certificate
/// `<n>-cert.pem`, for 127.0.0.1 and localhost) in `d` with the `openssl` command, and a
/// second, unrelated CA (`other-*`) with one client certificate of its own.
#[cfg(feature = "tls")]
fn certificates(d: &Path, names: &[&str]) {
    let run = |args: &[&str]| {
        let o = Command::new("openssl")
            .args(args)
            .current_dir(d)
            .output()
            .expect("the openssl command (apt-get install openssl)");
        assert!(o.status.success(), "openssl {args:?}: {}", text(&o));
    };
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    for ca in ["ca", "other-ca"] {
        let (key, cert, subj) = (
            format!("{ca}-key.pem"),
            format!("{ca}-cert.pem"),
            format!("/CN={ca}"),
        );
        let mut a = vec!["req", "-x509"];
        a.extend(ec);
        a.extend(["-days", "2", "-subj", &subj, "-keyout", &key, "-out", &cert]);
        run(&a);
    }
    std::fs::write(d.join("san.ext"), "subjectAltName=IP:127.0.0.1,DNS:localhost\n").unwrap();
    let leaves: Vec<(&str, &str)> = names
        .iter()
        .map(|n| (*n, "ca"))
        .chain([("stranger", "other-ca")])
        .collect();
    for (n, ca) in leaves {
        let (key, csr, cert, subj) = (
            format!("{n}-key.pem"),
            format!("{n}.csr"),
            format!("{n}-cert.pem"),
            format!("/CN={n}"),
        );
        let mut a = vec!["req"];
        a.extend(ec);
        a.extend(["-subj", &subj, "-keyout", &key, "-out", &csr]);
        run(&a);
        let (cak, cac) = (format!("{ca}-key.pem"), format!("{ca}-cert.pem"));
        run(&[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            &cac,
            "-CAkey",
            &cak,
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            "san.ext",
            "-out",
            &cert,
        ]);
    }
}

#[cfg(feature = "tls")]
#[test]
fn a_tls_router_with_mutual_certificates_admits_only_its_clients() {
    if Command::new("openssl").arg("version").output().is_err() {
        // CI installs it (.ci/run); elsewhere say why the test does nothing.
        assert!(std::env::var_os("CI").is_none(), "CI needs the openssl command");
        eprintln!("skipped: no openssl command to make test certificates (apt-get install openssl)");
        return;
    }
    let d = dir("tls");
    certificates(&d, &["router", "client"]);
    let port = free_port();
    let p = |f: &str| d.join(f).display().to_string();
    let dict = d.join("credentials.txt");
    std::fs::write(&dict, "client:q-secret\n").unwrap();
    let router_cfg = d.join("router.json5");
    std::fs::write(
        &router_cfg,
        format!(
            "{{ mode: \"router\", listen: {{ endpoints: [\"tls/127.0.0.1:{port}\"] }},
               scouting: {{ multicast: {{ enabled: false }} }},
               transport: {{ link: {{ tls: {{ listen_private_key: \"{}\", listen_certificate: \"{}\",
                                             root_ca_certificate: \"{}\", enable_mtls: true }} }},
                            auth: {{ usrpwd: {{ dictionary_file: \"{}\" }} }} }} }}",
            p("router-key.pem"),
            p("router-cert.pem"),
            p("ca-cert.pem"),
            dict.display()
        ),
    )
    .unwrap();
    let mut srv = serve_router(&d, &router_cfg);
    // A client config: its certificate (or none), and its password.
    let client = |name: &str, cert: Option<&str>, password: &str| {
        let cert = cert
            .map(|c| {
                format!(
                    "connect_private_key: \"{}\", connect_certificate: \"{}\",",
                    p(&format!("{c}-key.pem")),
                    p(&format!("{c}-cert.pem"))
                )
            })
            .unwrap_or_default();
        let f = d.join(format!("{name}.json5"));
        std::fs::write(
            &f,
            format!(
                "{{ mode: \"client\", connect: {{ endpoints: [\"tls/127.0.0.1:{port}\"] }},
                   scouting: {{ multicast: {{ enabled: false }} }},
                   transport: {{ link: {{ tls: {{ root_ca_certificate: \"{}\", enable_mtls: true, {cert} }} }},
                                auth: {{ usrpwd: {{ user: \"client\", password: \"{password}\" }} }} }} }}",
                p("ca-cert.pem")
            ),
        )
        .unwrap();
        f
    };
    let good = query(Some(&client("good", Some("client"), "q-secret")), port);
    assert!(
        good.status.success(),
        "the right certificate and password were refused: {}",
        text(&good)
    );
    assert!(
        String::from_utf8_lossy(&good.stdout).contains("\"action\""),
        "{}",
        text(&good)
    );
    for (name, cert, pw) in [
        ("no-certificate", None, "q-secret"),
        ("foreign-ca", Some("stranger"), "q-secret"),
        ("wrong-password", Some("client"), "guess"),
    ] {
        let o = query(Some(&client(name, cert, pw)), port);
        assert!(!o.status.success(), "{name} answered: {}", text(&o));
    }
    // Plain TCP to the TLS port: no session.
    assert!(!query(None, port).status.success());
    // A worker without a certificate never joins; one with its certificate and account
    // does the work of a coordinator that has both too.
    let (mut w0, log0) = worker(&d, "uncertified", &client("uncertified", None, "q-secret"));
    let (mut w1, log1) = worker(&d, "certified", &client("certified", Some("client"), "q-secret"));
    let out = d.join("remote.json");
    let (o, killed) = finish(
        train(&client("coordinator", Some("client"), "q-secret"), &out),
        Duration::from_secs(120),
    );
    let log = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    // The workers' logs too: in session 20's CI (2 of 4 runs, never alone) the certified
    // worker's session was lost about 100 ms after its hello, and only the coordinator's
    // side of that was on record.
    // Whether each worker process is still alive tells a lost session from a dead worker.
    let state = |w: &mut Proc| match w.0.try_wait() {
        Ok(None) => "still running".to_string(),
        Ok(Some(s)) => format!("exited: {s}"),
        Err(e) => format!("unknown: {e}"),
    };
    assert!(
        !killed && o.status.success(),
        "{}\ncertified worker ({}), its log:\n{}\nuncertified worker ({}), its log:\n{}\n\
         router ({}), its log:\n{}",
        text(&o),
        state(&mut w1),
        log(&log1),
        state(&mut w0),
        log(&log0),
        state(&mut srv),
        log(&d.join("router.log"))
    );
    let batches = |l: &str| {
        l.lines()
            .filter(|x| x.contains("batch ") && x.contains(" on "))
            .count()
    };
    assert!(
        batches(&log(&log1)) > 0,
        "the certified worker got no batch: {}",
        log(&log1)
    );
    assert!(!log(&log0).contains("worker ready"), "{}", log(&log0));
    assert_eq!(batches(&log(&log0)), 0);
}
