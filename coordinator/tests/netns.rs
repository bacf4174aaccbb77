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
//! The namespaces are deleted when the test's `Net` is dropped, also when the test
//! fails (unwinding); names carry the process id, and namespaces left by a killed run of
//! an earlier process are deleted at start. Without root (or without `ip`), each test
//! prints why it skips and passes.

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

fn finish(mut child: Child, timeout: Duration) -> Output {
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("timed out; stderr: {}", String::from_utf8_lossy(&o.stderr));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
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

/// The coordinator (host 0) training over `workers` workers (hosts 1..), each behind a
/// relay adding `delay` each way; `during` runs while it trains. Returns the policy, the
/// wall time, the coordinator's stderr and the worker processes.
fn train_over(
    net: &Net,
    d: &Path,
    workers: usize,
    delay: Duration,
    extra: &[&str],
    worker_extra: &[&str],
    during: impl FnOnce(&[Proc]),
) -> (Vec<u8>, Duration, String, Vec<Proc>) {
    let port = 7447;
    let listen = format!("tcp/{}:{port}", net.addr(0));
    let out = d.join("p.json");
    let mut args = train_args(&out);
    args.extend(["--workers", "zenoh", "--listen", &listen, "--min-workers"].map(String::from));
    args.push(workers.to_string());
    args.extend(extra.iter().map(|s| s.to_string()));
    let t0 = Instant::now();
    let coord = net
        .ttpi(0)
        .args(&args)
        .env("RUST_LOG", "warn,coordinator=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let upstream: SocketAddr = format!("{}:{port}", net.addr(0)).parse().unwrap();
    let procs: Vec<Proc> = (1..=workers)
        .map(|h| {
            let relay = delay_relay(net.ns(h), upstream, delay, stop.clone());
            let log = d.join(format!("w{h}.log"));
            let child = net
                .ttpi(h)
                .args(["worker", "--id", &format!("w{h}"), "--threads", "1"])
                .args(["--connect", &format!("tcp/127.0.0.1:{relay}")])
                .args(worker_extra)
                .env("RUST_LOG", "warn,worker=debug")
                .stdout(Stdio::null())
                .stderr(std::fs::File::create(&log).unwrap())
                .spawn()
                .unwrap();
            Proc(child, log)
        })
        .collect();
    during(&procs);
    let o = finish(coord, Duration::from_secs(300));
    let wall = t0.elapsed();
    stop.store(true, Ordering::Relaxed);
    let err = String::from_utf8_lossy(&o.stderr).into_owned() + &String::from_utf8_lossy(&o.stdout);
    (std::fs::read(&out).unwrap(), wall, err, procs)
}

#[test]
fn delayed_namespaced_workers_give_the_in_process_policy() {
    if let Some(why) = unsupported() {
        eprintln!("skipped: {why}");
        return;
    }
    let (want, t_local) = reference();
    let net = Net::new(1, 3).unwrap();
    let d = dir("delayed");
    let (got, wall, log, procs) = train_over(&net, &d, 2, Duration::from_millis(2), &[], &[], |_| {});
    assert_eq!(got, want, "policy over delayed namespaced workers differs");
    for p in &procs {
        assert!(p.log().contains(" on "), "a worker got no batch: {}", p.log());
    }
    // Reported, not asserted (timings belong to benchmarks): with --nocapture.
    let rounds = log
        .lines()
        .find(|l| l.starts_with("rounds:"))
        .unwrap_or("no rounds line");
    println!("in process {t_local:.2?}; 2 namespaced workers, 2 ms each way: {wall:.2?}; {rounds}");
}

#[test]
fn a_link_down_for_10_s_is_survived() {
    if let Some(why) = unsupported() {
        eprintln!("skipped: {why}");
        return;
    }
    let (want, _) = reference();
    let net = Net::new(2, 3).unwrap();
    let d = dir("link-down");
    let lease = ["--lease", "2"];
    let (got, _, log, procs) = train_over(&net, &d, 2, Duration::ZERO, &lease, &lease, |w| {
        let t0 = Instant::now();
        while !w[0].log().contains(" on ") {
            assert!(t0.elapsed() < Duration::from_secs(60), "worker 1 never evaluated");
            std::thread::sleep(Duration::from_millis(20));
        }
        net.link(1, false);
        std::thread::sleep(Duration::from_secs(10));
        net.link(1, true);
    });
    assert_eq!(got, want, "policy differs after a partition");
    assert!(
        log.contains("worker lost"),
        "the coordinator never noticed the partition: {log}"
    );
    assert!(procs[1].log().contains(" on "), "worker 2 got no batch");
}
