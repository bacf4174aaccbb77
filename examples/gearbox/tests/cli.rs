//! The example's binaries end to end: `gearbox-ttpi` knows `gearbox` besides the built-in
//! systems, trains it to the protocol, and trains it byte-identically on a
//! `gearbox-worker` over zenoh (loopback).

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn ttpi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gearbox-ttpi"))
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("gearbox").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Waits for `child` at most `timeout`, killing it (and failing) past that.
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
    child.wait_with_output().unwrap()
}

/// A child process killed when dropped (a failing test leaves nothing running).
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn systems_lists_gearbox_after_the_builtin_ones() {
    let out = ok(ttpi().arg("systems").output().unwrap());
    let (hm, gb) = (out.find("hard-move").unwrap(), out.find("gearbox").unwrap());
    assert!(hm < gb, "{out}");
    assert!(out.contains("x_nodes"), "its parameters are listed: {out}");
}

#[test]
fn gearbox_trains_to_the_protocol() {
    let d = dir("train");
    let p = d.join("p.json");
    ok(ttpi()
        .args(["train", "gearbox", "--eval-episodes", "0", "--out"])
        .arg(&p)
        .output()
        .unwrap());
    // `ttpi eval --json` of the policy: the protocol's 100 episodes.
    let rate = |extra: &[&str]| -> f64 {
        let json = ok(ttpi()
            .arg("eval")
            .arg(&p)
            .arg("--json")
            .args(extra)
            .output()
            .unwrap());
        json.split("\"success_rate\":")
            .nth(1)
            .and_then(|r| r.split([',', '}']).next())
            .and_then(|x| x.parse().ok())
            .unwrap_or_else(|| panic!("no success rate: {json}"))
    };
    let policy = rate(&[]);
    assert!(policy >= 0.95, "success {policy}");
    // The do-nothing baseline fails on most episodes: the policy is doing the work.
    let baseline = rate(&["--baseline"]);
    assert!(baseline < 0.2, "baseline success {baseline}");
}

#[test]
fn a_gearbox_worker_gives_the_in_process_policy() {
    let d = dir("remote");
    let (local, remote) = (d.join("local.json"), d.join("remote.json"));
    let train = |out: &Path| {
        let mut c = ttpi();
        c.args([
            "train",
            "gearbox",
            "--set",
            "max_iterations=4",
            "--eval-episodes",
            "0",
            "--out",
        ])
        .arg(out);
        c
    };
    ok(train(&local).output().unwrap());
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let coord = train(&remote)
        .args(["--workers", "zenoh", "--listen", &ep, "--min-workers", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let _worker = Proc(
        Command::new(env!("CARGO_BIN_EXE_gearbox-worker"))
            .args(["--connect", &ep, "--threads", "1", "--id", "gw"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let o = finish(coord, Duration::from_secs(120));
    let stdout = ok(o);
    assert!(stdout.contains("dispatch: "), "it ran on the worker: {stdout}");
    assert_eq!(std::fs::read(&remote).unwrap(), std::fs::read(&local).unwrap());
}
