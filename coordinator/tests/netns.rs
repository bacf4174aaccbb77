//! Multi-host tests: the coordinator and each worker in a network namespace of its own,
//! joined by veth links to a bridge in another namespace this test creates (private
//! addresses `10.213.<net>.0/24`, nothing else touched), with an added one-way delay.
//!
//! This kernel has no `netem` qdisc, so the delay is a user-space TCP relay
//! (`examples/delay_relay.rs`, also a binary for manual measurements): a thread
//! entered (`setns`) into the worker's namespace listens on that namespace's loopback,
//! and forwards each chunk it reads to the coordinator over the bridge `delay` later, in
//! both directions (chunks keep their order; throughput is not limited). The worker
//! connects to the relay, so every byte between the two crosses the namespaces' link and
//! the delay.
//!
//! Tests, each against the in-process policy byte for byte: 2 workers behind 2 ms; a
//! link down for 10 s and back; a SIGKILLed worker; a late worker; a coordinator killed
//! after its first checkpoint and resumed; a sweep against its single runs.
//!
//! The namespaces are deleted when the test's `Net` is dropped, also when the test
//! fails (unwinding); names carry the process id, and namespaces left by a killed run of
//! an earlier process are deleted at start. Without root (or without `ip`), each test
//! prints why it skips and passes.

mod common;
#[path = "../examples/delay_relay.rs"]
mod relay;

use std::net::{SocketAddr, TcpListener};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::channel;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

/// A small hard-move training (the one `cluster.rs` uses).
const HARD_MOVE: &[&str] = &[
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
    "max_iterations=4",
];

const PREFIX: &str = "ttpit";

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_ttpi")
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("netns").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sh(args: &[&str]) -> Result<(), String> {
    let o = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| format!("{}: {e}", args[0]))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

/// Why these tests cannot run here, if they cannot.
fn unsupported() -> Option<String> {
    static WHY: OnceLock<Option<String>> = OnceLock::new();
    WHY.get_or_init(|| {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return Some("not root: network namespaces need CAP_SYS_ADMIN".into());
        }
        let probe = format!("{PREFIX}{}probe", std::process::id());
        let r = sh(&["ip", "netns", "add", &probe]);
        let _ = sh(&["ip", "netns", "del", &probe]);
        remove_stale();
        r.err()
    })
    .clone()
}

/// Deletes namespaces of this test left by processes that no longer run.
fn remove_stale() {
    let Ok(o) = Command::new("ip").args(["netns", "list"]).output() else {
        return;
    };
    for line in String::from_utf8_lossy(&o.stdout).lines() {
        let name = line.split_whitespace().next().unwrap_or("");
        let Some(rest) = name.strip_prefix(PREFIX) else {
            continue;
        };
        let pid: String = rest.chars().take_while(char::is_ascii_digit).collect();
        if !pid.is_empty() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = sh(&["ip", "netns", "del", name]);
        }
    }
}

/// Hosts on one bridge: host `k` (0 = the coordinator) is namespace `<prefix>-h<k>` with
/// address `10.213.<net>.<k + 1>` on its `eth0`.
struct Net {
    names: Vec<String>,
    net: u8,
}

impl Net {
    fn new(net: u8, hosts: usize) -> Result<Net, String> {
        let base = format!("{PREFIX}{}n{net}", std::process::id());
        let mut n = Net {
            names: vec![format!("{base}br")],
            net,
        };
        sh(&["ip", "netns", "add", &n.names[0]])?;
        let br = n.names[0].clone();
        sh(&["ip", "-n", &br, "link", "add", "br0", "type", "bridge"])?;
        sh(&["ip", "-n", &br, "link", "set", "br0", "up"])?;
        for k in 0..hosts {
            let ns = format!("{base}h{k}");
            sh(&["ip", "netns", "add", &ns])?;
            n.names.push(ns.clone());
            let port = format!("p{k}");
            sh(&[
                "ip", "-n", &ns, "link", "add", "eth0", "type", "veth", "peer", "name", &port, "netns", &br,
            ])?;
            sh(&["ip", "-n", &br, "link", "set", &port, "master", "br0", "up"])?;
            let addr = format!("{}/24", n.addr(k));
            sh(&["ip", "-n", &ns, "addr", "add", &addr, "dev", "eth0"])?;
            sh(&["ip", "-n", &ns, "link", "set", "eth0", "up"])?;
            sh(&["ip", "-n", &ns, "link", "set", "lo", "up"])?;
        }
        Ok(n)
    }

    fn addr(&self, host: usize) -> String {
        format!("10.213.{}.{}", self.net, host + 1)
    }

    fn ns(&self, host: usize) -> &str {
        &self.names[host + 1]
    }

    /// `ttpi args..` in host `host`'s namespace.
    fn ttpi(&self, host: usize) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", self.ns(host), bin()]);
        c
    }

    /// Takes host `host`'s link down (`up = false`) or up again.
    fn link(&self, host: usize, up: bool) {
        sh(&[
            "ip",
            "-n",
            self.ns(host),
            "link",
            "set",
            "eth0",
            if up { "up" } else { "down" },
        ])
        .unwrap();
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for n in self.names.iter().rev() {
            let _ = sh(&["ip", "netns", "del", n]);
        }
    }
}

/// Runs `f` in a new thread entered into namespace `ns` (threads it spawns inherit it).
fn in_ns<T: Send + 'static>(ns: &str, f: impl FnOnce() -> T + Send + 'static) -> std::thread::JoinHandle<T> {
    let path = format!("/var/run/netns/{ns}");
    std::thread::spawn(move || {
        let fd = std::fs::File::open(&path).expect("namespace file");
        // SAFETY: setns on an open namespace fd affects only this thread.
        let r = unsafe { libc::setns(fd.as_raw_fd(), libc::CLONE_NEWNET) };
        assert_eq!(r, 0, "setns {path}: {}", std::io::Error::last_os_error());
        f()
    })
}

/// A relay in namespace `ns` from its loopback port (returned) to `upstream`, adding
/// `delay` each way. Runs until `stop` is set.
fn delay_relay(ns: &str, upstream: SocketAddr, delay: Duration, stop: Arc<AtomicBool>) -> u16 {
    let (tx, rx) = channel();
    in_ns(ns, move || {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        tx.send(l.local_addr().unwrap().port()).unwrap();
        relay::serve(l, upstream, delay, stop);
    });
    rx.recv().unwrap()
}

/// A child killed when dropped.
struct Proc(Child, PathBuf);

impl Proc {
    fn log(&self) -> String {
        std::fs::read_to_string(&self.1).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn train_args(out: &Path) -> Vec<String> {
    let mut a: Vec<String> = vec!["train".into(), "hard-move".into()];
    a.extend(HARD_MOVE.iter().map(|s| s.to_string()));
    a.extend(["--eval-episodes", "0", "--out"].map(String::from));
    a.push(out.to_str().unwrap().into());
    a
}

/// [`common::finish`], and the process must have succeeded.
fn finish(child: Child, timeout: Duration) -> Output {
    let o = common::finish(child, timeout);
    assert!(
        o.status.success(),
        "ttpi failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The in-process policy (trained once per test binary) and its wall time.
fn reference() -> (Vec<u8>, Duration) {
    static REF: OnceLock<(Vec<u8>, Duration)> = OnceLock::new();
    REF.get_or_init(|| {
        let out = dir("ref").join("p.json");
        let t0 = Instant::now();
        let o = Command::new(bin()).args(train_args(&out)).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (std::fs::read(&out).unwrap(), t0.elapsed())
    })
    .clone()
}

/// The in-process policy with `actuators` (not cached: for the sweep's other points).
fn reference_with(d: &Path, actuators: u32) -> Vec<u8> {
    let out = d.join(format!("ref-{actuators}.json"));
    let mut args = train_args(&out);
    args.extend(["--set".to_string(), format!("actuators={actuators}")]);
    let o = Command::new(bin()).args(args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read(&out).unwrap()
}

const PORT: u16 = 7447;

/// `ttpi ARGS --workers zenoh --listen <host 0>:7447 --min-workers N` in host 0.
fn coordinator(net: &Net, args: &[String], min_workers: usize, extra: &[&str]) -> Child {
    let listen = format!("tcp/{}:{PORT}", net.addr(0));
    net.ttpi(0)
        .args(args)
        .args([
            "--workers",
            "zenoh",
            "--listen",
            &listen,
            "--min-workers",
            &min_workers.to_string(),
        ])
        .args(extra)
        .env("RUST_LOG", "warn,coordinator=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// `ttpi worker` in host `h`, connected through a relay (in its namespace) that adds
/// `delay` each way to the coordinator's port; logs to `d/w<h>.log`.
fn worker(net: &Net, d: &Path, h: usize, delay: Duration, stop: &Arc<AtomicBool>, extra: &[&str]) -> Proc {
    let upstream: SocketAddr = format!("{}:{PORT}", net.addr(0)).parse().unwrap();
    let relay = delay_relay(net.ns(h), upstream, delay, stop.clone());
    let log = d.join(format!("w{h}.log"));
    let child = net
        .ttpi(h)
        .args(["worker", "--id", &format!("w{h}"), "--threads", "1"])
        .args(["--connect", &format!("tcp/127.0.0.1:{relay}")])
        .args(extra)
        .env("RUST_LOG", "warn,worker=debug")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    Proc(child, log)
}

/// Batches a worker's log shows it evaluated.
fn batches(p: &Proc) -> usize {
    p.log()
        .lines()
        .filter(|l| l.contains(" on ") && l.contains("batch "))
        .count()
}

fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Stops the relays when dropped.
struct Relays(Arc<AtomicBool>);

impl Drop for Relays {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Everything a test prints of a finished process.
fn text(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned() + &String::from_utf8_lossy(&o.stdout)
}

macro_rules! need_namespaces {
    () => {
        if let Some(why) = unsupported() {
            eprintln!("skipped: {why}");
            return;
        }
    };
}

#[test]
fn delayed_namespaced_workers_give_the_in_process_policy() {
    need_namespaces!();
    let (want, t_local) = reference();
    let net = Net::new(1, 3).unwrap();
    let d = dir("delayed");
    let relays = Relays(Arc::new(AtomicBool::new(false)));
    let t0 = Instant::now();
    let c = coordinator(&net, &train_args(&d.join("p.json")), 2, &[]);
    let w: Vec<Proc> = (1..=2)
        .map(|h| worker(&net, &d, h, Duration::from_millis(2), &relays.0, &[]))
        .collect();
    let o = finish(c, Duration::from_secs(300));
    let wall = t0.elapsed();
    assert_eq!(
        std::fs::read(d.join("p.json")).unwrap(),
        want,
        "policy over delayed namespaced workers differs"
    );
    assert!(w.iter().all(|p| batches(p) > 0), "a worker got no batch");
    // Reported, not asserted (timings belong to benchmarks): with --nocapture.
    let log = text(&o);
    let rounds = log
        .lines()
        .find(|l| l.starts_with("rounds:"))
        .unwrap_or("no rounds line");
    println!("in process {t_local:.2?}; 2 namespaced workers, 2 ms each way: {wall:.2?}; {rounds}");
}

#[test]
fn a_link_down_for_10_s_is_survived() {
    need_namespaces!();
    let (want, _) = reference();
    let net = Net::new(2, 3).unwrap();
    let d = dir("link-down");
    let relays = Relays(Arc::new(AtomicBool::new(false)));
    let lease = ["--lease", "2"];
    let c = coordinator(&net, &train_args(&d.join("p.json")), 2, &lease);
    // Slowed (60 ms a batch), so that the training outlasts the partition.
    let slow = ["--lease", "2", "--debug-delay-ms", "60"];
    let w: Vec<Proc> = (1..=2)
        .map(|h| worker(&net, &d, h, Duration::ZERO, &relays.0, &slow))
        .collect();
    wait_until("worker 1 to evaluate", || batches(&w[0]) > 0);
    net.link(1, false);
    std::thread::sleep(Duration::from_secs(10));
    let during = batches(&w[1]);
    net.link(1, true);
    let log = text(&finish(c, Duration::from_secs(300)));
    assert_eq!(
        std::fs::read(d.join("p.json")).unwrap(),
        want,
        "policy differs after a partition"
    );
    assert!(
        log.contains("worker lost"),
        "the coordinator never noticed the partition: {log}"
    );
    assert!(during > 0, "worker 2 did nothing while worker 1 was cut off");
    let joined = |id: &str| {
        log.lines()
            .filter(|l| l.contains("worker joined") && l.ends_with(id))
            .count()
    };
    assert!(
        joined("w1") >= 2,
        "worker 1 did not come back after the link did: {log}"
    );
}

#[test]
fn a_killed_namespaced_worker_is_survived() {
    need_namespaces!();
    let (want, _) = reference();
    let net = Net::new(3, 3).unwrap();
    let d = dir("kill");
    let relays = Relays(Arc::new(AtomicBool::new(false)));
    let c = coordinator(&net, &train_args(&d.join("p.json")), 2, &["--batch-size", "8"]);
    let _a = worker(&net, &d, 1, Duration::from_millis(2), &relays.0, &[]);
    let mut b = worker(
        &net,
        &d,
        2,
        Duration::from_millis(2),
        &relays.0,
        &["--debug-delay-ms", "30"],
    );
    wait_until("the victim to evaluate", || batches(&b) >= 5);
    let _ = b.0.kill(); // SIGKILL
    let log = text(&finish(c, Duration::from_secs(300)));
    assert!(log.contains("worker lost"), "{log}");
    assert_eq!(
        std::fs::read(d.join("p.json")).unwrap(),
        want,
        "policy differs after a worker was killed"
    );
}

#[test]
fn a_late_namespaced_worker_joins_and_gets_work() {
    need_namespaces!();
    let (want, _) = reference();
    let net = Net::new(4, 3).unwrap();
    let d = dir("late");
    let relays = Relays(Arc::new(AtomicBool::new(false)));
    let c = coordinator(&net, &train_args(&d.join("p.json")), 1, &["--batch-size", "8"]);
    let a = worker(
        &net,
        &d,
        1,
        Duration::from_millis(2),
        &relays.0,
        &["--debug-delay-ms", "5"],
    );
    wait_until("the first worker to evaluate", || batches(&a) >= 10);
    let b = worker(&net, &d, 2, Duration::from_millis(2), &relays.0, &[]);
    let log = text(&finish(c, Duration::from_secs(300)));
    assert!(log.contains("worker joined") && log.contains("w2"), "{log}");
    assert!(batches(&b) > 0, "the late worker got no batch: {}", b.log());
    assert_eq!(std::fs::read(d.join("p.json")).unwrap(), want);
}

#[test]
fn a_killed_coordinator_resumes_over_namespaced_workers() {
    need_namespaces!();
    let (want, _) = reference();
    let net = Net::new(5, 3).unwrap();
    let d = dir("resume");
    let relays = Relays(Arc::new(AtomicBool::new(false)));
    let (first, second) = (d.join("first.json"), d.join("second.json"));
    // A checkpoint after every iteration, so the kill finds one.
    let mut args = train_args(&first);
    args.extend(["--checkpoint-every", "0"].map(String::from));
    let mut c = coordinator(&net, &args, 2, &[]);
    // Workers slowed down, so that the coordinator is killed before its last iteration.
    let slow = ["--debug-delay-ms", "20"];
    let w: Vec<Proc> = (1..=2)
        .map(|h| worker(&net, &d, h, Duration::from_millis(2), &relays.0, &slow))
        .collect();
    wait_until("the first checkpoint", || first.exists());
    let _ = c.kill(); // SIGKILL: the checkpoint holds the iterations done
    let _ = c.wait();
    let resume: Vec<String> = ["train", "hard-move", "--resume", first.to_str().unwrap()]
        .iter()
        .chain(&["--eval-episodes", "0", "--out", second.to_str().unwrap()])
        .map(|s| s.to_string())
        .collect();
    let log = text(&finish(
        coordinator(&net, &resume, 2, &[]),
        Duration::from_secs(300),
    ));
    assert!(log.contains("trained hard-move"), "{log}");
    assert_eq!(
        std::fs::read(&second).unwrap(),
        want,
        "the resumed policy differs from an uninterrupted run"
    );
    assert!(
        w.iter().all(|p| p.log().contains("coordinator lost")),
        "workers did not see the crash"
    );
}

#[test]
fn a_sweep_over_delayed_namespaced_workers_gives_the_single_runs() {
    need_namespaces!();
    let net = Net::new(6, 3).unwrap();
    let d = dir("sweep");
    let relays = Relays(Arc::new(AtomicBool::new(false)));
    let mut args: Vec<String> = ["sweep", "hard-move", "--grid", "actuators=3,4"]
        .map(String::from)
        .to_vec();
    args.extend(HARD_MOVE.iter().map(|s| s.to_string()));
    args.extend(["--eval-episodes", "0", "--json", "--out-dir"].map(String::from));
    args.push(d.to_str().unwrap().into());
    let c = coordinator(&net, &args, 2, &[]);
    let w: Vec<Proc> = (1..=2)
        .map(|h| worker(&net, &d, h, Duration::from_millis(2), &relays.0, &[]))
        .collect();
    let o = finish(c, Duration::from_secs(300));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON summary");
    assert_eq!(summary["jobs"].as_array().map(Vec::len), Some(2), "{summary}");
    let singles = [(3, reference().0), (4, reference_with(&d, 4))];
    for (n, want) in singles {
        let got = std::fs::read(d.join(format!("hard-move_actuators-{n}.json"))).unwrap();
        assert!(
            got == want,
            "sweep policy for actuators={n} differs from its single run"
        );
    }
    assert!(w.iter().all(|p| batches(p) > 0), "a worker got no batch");
}
