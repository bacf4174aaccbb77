//! Multi-process tests of the cluster on loopback: `ttpi train --workers zenoh` with
//! worker processes gives the in-process policy byte for byte, also when a worker is
//! SIGKILLed mid-training or joins late; a sweep over two workers gives the policies of
//! single runs; `ttpi serve` answers a query from another process.
//!
//! Workers are `ttpi worker` processes (the `ttpi-worker` binary's code, in the binary
//! this package builds, so the test never runs a stale executable); `worker/tests/`
//! drives the real `ttpi-worker` binary with malformed messages. Every process gets its
//! own free port and multicast scouting is off, so tests in parallel do not meet.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

mod common;
use common::{finish, free_endpoint};

/// hard-move, 3 actuators, 16 state nodes: a small training that still takes several
/// hundred batches of the size used below.
const HARD_MOVE: &[&str] = &[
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

fn ttpi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ttpi"))
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cluster").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A child process killed when dropped (a failing test leaves nothing running).
struct Proc {
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Starts `ttpi worker --id ID --connect EP`, logging each batch (debug) to `d/ID.log`.
fn worker(d: &Path, id: &str, ep: &str) -> Proc {
    slow_worker(d, id, ep, 0)
}

/// A worker that waits `delay_ms` before each reply, so that it always has batches in
/// flight while the training runs.
fn slow_worker(d: &Path, id: &str, ep: &str, delay_ms: u32) -> Proc {
    worker_with(d, id, ep, delay_ms, &[])
}

/// A worker with extra flags (`--mode client`, ...).
fn worker_with(d: &Path, id: &str, ep: &str, delay_ms: u32, extra: &[&str]) -> Proc {
    let log = d.join(format!("{id}.log"));
    let delay = delay_ms.to_string();
    let child = ttpi()
        .args([
            "worker",
            "--id",
            id,
            "--connect",
            ep,
            "--threads",
            "1",
            "--debug-delay-ms",
            &delay,
        ])
        .args(extra)
        .env("RUST_LOG", "warn,worker=debug")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("ttpi worker starts");
    Proc { child, log }
}

/// Batches a worker's log shows it evaluated.
fn batches_in(log: &str) -> usize {
    log.lines()
        .filter(|l| l.contains(" on ") && l.contains("batch "))
        .count()
}

/// Cross jobs a worker's log shows it ran.
fn cross_jobs_in(log: &str) -> usize {
    log.lines()
        .filter(|l| l.contains("cross ") && l.contains(" evaluations in "))
        .count()
}

/// After a worker was SIGKILLed: the training ends with the in-process policy `want`,
/// and says the worker was lost. Its batches in flight are sent again; it may have had
/// none when it died (between two requests, or while a new model was being put to it),
/// which the loss line says.
fn survives_the_kill(coord: Child, out: &Path, want: &[u8]) {
    let o = ok(finish(coord, Duration::from_secs(120)));
    let err = plain(&String::from_utf8_lossy(&o.stderr));
    assert!(err.contains("worker lost"), "{err}");
    assert!(
        err.contains("re-dispatching batch") || err.contains("in_flight=0"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(out).unwrap(),
        want,
        "policy differs after a worker was killed"
    );
}

/// `log` without ANSI colour sequences (`ESC [ ... m`), for matching `key=value` fields.
fn plain(log: &str) -> String {
    let mut out = String::with_capacity(log.len());
    let mut chars = log.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn train_args(system_extra: &[&str], out: &Path) -> Vec<String> {
    let mut a: Vec<String> = vec!["train".into(), "hard-move".into()];
    a.extend(HARD_MOVE.iter().map(|s| s.to_string()));
    a.extend(system_extra.iter().map(|s| s.to_string()));
    a.extend(["--eval-episodes", "0", "--out"].map(String::from));
    a.push(out.to_str().unwrap().into());
    a
}

fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "ttpi failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The in-process policy of hard-move with `actuators`, trained once per test binary.
fn reference(actuators: u32) -> Vec<u8> {
    static REFS: OnceLock<std::sync::Mutex<std::collections::BTreeMap<u32, Vec<u8>>>> = OnceLock::new();
    // Held while training, so that concurrent tests neither train twice nor share a
    // half-written directory.
    let mut refs = REFS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some(b) = refs.get(&actuators) {
        return b.clone();
    }
    let d = dir(&format!("ref-{actuators}"));
    let out = d.join("p.json");
    let set = format!("actuators={actuators}");
    ok(ttpi().args(train_args(&["--set", &set], &out)).output().unwrap());
    let b = std::fs::read(&out).unwrap();
    refs.insert(actuators, b.clone());
    b
}

/// Starts a remote training with `extra` flags on a free endpoint; its stderr is piped.
fn remote_train(out: &Path, ep: &str, batch: &str, extra: &[&str]) -> Child {
    let mut args = train_args(&["--set", "actuators=3"], out);
    args.extend(
        ["--workers", "zenoh", "--listen", ep, "--batch-size", batch]
            .iter()
            .map(|s| s.to_string()),
    );
    args.extend(extra.iter().map(|s| s.to_string()));
    ttpi()
        .args(args)
        .env("RUST_LOG", "warn,coordinator=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn two_workers_give_the_in_process_policy() {
    let want = reference(3);
    let d = dir("two");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "64", &["--min-workers", "2"]);
    let a = worker(&d, "wa", &ep);
    let b = worker(&d, "wb", &ep);
    let o = ok(finish(coord, Duration::from_secs(120)));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("dispatch: "), "{stdout}");
    // The busy line: the workers reported their CPU time with their batches.
    let work: f64 = stdout
        .split("workers ")
        .nth(1)
        .and_then(|r| r.split(" CPU-s").next())
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no busy line: {stdout}"));
    assert!(work > 0.0 && stdout.contains("coordinator share"), "{stdout}");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        want,
        "remote policy differs from in-process"
    );
    let (na, nb) = (batches_in(&a.log()), batches_in(&b.log()));
    assert!(na > 0 && nb > 0, "both workers evaluate: {na} and {nb} batches");
    // Each worker logs its coordinator's arrival (and, as it exits, its loss).
    assert!(a.log().contains("coordinator connected"), "{}", a.log());
}

/// `--cross-on workers`: each advantage cross and each value update's cross runs on one
/// worker as a cross job; the policy is the in-process one byte for byte, and the report
/// counts the jobs.
#[test]
fn cross_jobs_on_workers_give_the_in_process_policy() {
    let want = reference(3);
    let d = dir("crossjobs");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "64", &["--min-workers", "2", "--cross-on", "workers"]);
    let a = worker(&d, "ca", &ep);
    let b = worker(&d, "cb", &ep);
    let o = ok(finish(coord, Duration::from_secs(120)));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("cross jobs, each on one worker"), "{stdout}");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        want,
        "the policy with cross jobs differs from in-process"
    );
    let (ja, jb) = (cross_jobs_in(&a.log()), cross_jobs_in(&b.log()));
    // The initial advantage, then 4 iterations of 3 value updates and an advantage.
    assert_eq!(ja + jb, 17, "cross jobs on the workers: {ja} + {jb}");
    assert!(stdout.contains(" 0 re-dispatched"), "{stdout}");
    // Each job went right behind its puts (the job spec once per worker, a value model
    // per job), and never found them missing: the worker stores puts in order.
    let pipelined: u64 = stdout
        .split(" puts pipelined")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(pipelined >= 17, "{stdout}");
    assert!(stdout.contains(" 0 missing"), "{stdout}");
    // The value crosses read the advantage their worker kept: no worker is sent it.
    let logs = a.log() + &b.log();
    let kept: Vec<&str> = logs
        .lines()
        .filter_map(|l| l.split("kept as model ").nth(1))
        .map(str::trim)
        .collect();
    assert_eq!(kept.len(), 5, "{logs}");
    for k in kept {
        assert!(
            !logs.contains(&format!("model {k} (")),
            "kept model {k} was sent: {logs}"
        );
    }
    // Asked for without workers: refused, not ignored.
    let o = ttpi()
        .args(train_args(&["--set", "actuators=3"], &d.join("q.json")))
        .args(["--cross-on", "workers"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--cross-on workers needs --workers zenoh"),
        "{err}"
    );
}

/// The worker running the cross jobs is killed: its job goes to the other worker, and
/// the policy is the in-process one.
#[test]
fn a_worker_killed_during_a_cross_job_is_survived() {
    let want = reference(3);
    let d = dir("crosskill");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "64", &["--min-workers", "2", "--cross-on", "workers"]);
    // Each reply held 300 ms, so that a job is in flight most of the time. Cross jobs
    // go to the first of two idle workers by id: "ka".
    let mut a = slow_worker(&d, "ka", &ep, 300);
    let _b = slow_worker(&d, "kb", &ep, 300);
    wait_until("the victim to run cross jobs", Duration::from_secs(60), || {
        cross_jobs_in(&a.log()) >= 2
    });
    a.kill(); // SIGKILL
    survives_the_kill(coord, &out, &want);
}

#[test]
fn client_workers_through_the_coordinator_as_router() {
    let want = reference(3);
    let d = dir("router");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "256", &["--min-workers", "2", "--mode", "router"]);
    let a = worker_with(&d, "ra", &ep, 0, &["--mode", "client"]);
    let b = worker_with(&d, "rb", &ep, 0, &["--mode", "client"]);
    ok(finish(coord, Duration::from_secs(120)));
    assert_eq!(std::fs::read(&out).unwrap(), want);
    assert!(batches_in(&a.log()) > 0 && batches_in(&b.log()) > 0);
}

#[test]
fn a_killed_worker_is_survived() {
    let want = reference(3);
    let d = dir("kill");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "8", &["--min-workers", "2"]);
    // Both slowed: the training (0.3 s with two fast workers) must outlast the victim's
    // first batches, which a 30 ms worker beside a fast one did not always get in time.
    let _a = slow_worker(&d, "ka", &ep, 3);
    let mut b = slow_worker(&d, "kb", &ep, 10);
    wait_until("the victim to evaluate", Duration::from_secs(60), || {
        batches_in(&b.log()) >= 5
    });
    b.kill(); // SIGKILL
    survives_the_kill(coord, &out, &want);
}

/// The only worker dies mid-training: the coordinator waits (`--min-workers 1`) instead of
/// failing, and a replacement finishes the same policy. (Session 20's CI saw a lone worker
/// lost between taking its slot and its model check counted as a refusal, and the run end
/// with "every worker refused the job or its model".)
#[test]
fn the_only_worker_lost_waits_for_a_replacement() {
    let want = reference(3);
    let d = dir("replace");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "8", &["--min-workers", "1"]);
    let mut a = slow_worker(&d, "ra", &ep, 5);
    wait_until("the first worker to evaluate", Duration::from_secs(60), || {
        batches_in(&a.log()) >= 5
    });
    // SIGKILL, then long enough for the coordinator to see the loss with work left.
    a.kill();
    std::thread::sleep(Duration::from_millis(500));
    let b = worker(&d, "rb", &ep);
    let o = ok(finish(coord, Duration::from_secs(120)));
    let err = plain(&String::from_utf8_lossy(&o.stderr));
    assert!(err.contains("worker lost"), "{err}");
    assert!(err.contains("worker joined") && err.contains("rb"), "{err}");
    assert!(
        batches_in(&b.log()) > 0,
        "the replacement got no batch: {}",
        b.log()
    );
    assert_eq!(
        std::fs::read(&out).unwrap(),
        want,
        "policy differs after the only worker was replaced"
    );
}

#[test]
fn a_late_worker_joins_and_gets_work() {
    let want = reference(3);
    let d = dir("late");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "8", &["--min-workers", "1"]);
    // Slowed down so that the training is still running when the second one is up.
    let a = slow_worker(&d, "la", &ep, 5);
    wait_until("the first worker to evaluate", Duration::from_secs(60), || {
        batches_in(&a.log()) >= 10
    });
    let b = worker(&d, "lb", &ep);
    let o = ok(finish(coord, Duration::from_secs(120)));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("worker joined") && err.contains("lb"), "{err}");
    assert!(
        batches_in(&b.log()) > 0,
        "the late worker got no batch: {}",
        b.log()
    );
    assert_eq!(std::fs::read(&out).unwrap(), want);
}

#[test]
fn a_sweep_over_two_workers_gives_the_single_runs() {
    let d = dir("sweep");
    let ep = free_endpoint();
    let mut args: Vec<String> = vec![
        "sweep".into(),
        "hard-move".into(),
        "--grid".into(),
        "actuators=3,4,5".into(),
    ];
    args.extend(HARD_MOVE.iter().map(|s| s.to_string()));
    args.extend(
        [
            "--eval-episodes",
            "0",
            "--workers",
            "zenoh",
            "--listen",
            &ep,
            "--min-workers",
            "2",
            "--json",
        ]
        .iter()
        .map(|s| s.to_string()),
    );
    args.push("--out-dir".into());
    args.push(d.to_str().unwrap().into());
    let sweep = ttpi()
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let a = worker(&d, "sa", &ep);
    let b = worker(&d, "sb", &ep);
    let o = ok(finish(sweep, Duration::from_secs(170)));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON summary");
    assert_eq!(summary["jobs"].as_array().unwrap().len(), 3, "{summary}");
    for n in [3, 4, 5] {
        let got = std::fs::read(d.join(format!("hard-move_actuators-{n}.json"))).unwrap();
        assert!(
            got == reference(n),
            "sweep policy for actuators={n} differs from its single run"
        );
    }
    assert!(batches_in(&a.log()) > 0 && batches_in(&b.log()) > 0);
    assert!(d.join("summary.json").exists());
}

#[test]
fn serve_answers_a_query_from_another_process() {
    let d = dir("serve");
    let policy = d.join("p.json");
    std::fs::write(&policy, reference(3)).unwrap();
    let ep = free_endpoint();
    let mut srv = ttpi()
        .args([
            "serve",
            policy.to_str().unwrap(),
            "--key",
            "ttpi/policy/test",
            "--listen",
            &ep,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(srv.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.starts_with("serving ttpi/policy/test"), "{line}");
    let _guard = Proc {
        child: srv,
        log: d.join("none"),
    };
    let q = |req: &str| {
        ttpi()
            .args(["query", req, "--key", "ttpi/policy/test", "--connect", &ep])
            .output()
            .unwrap()
    };
    let state = [0.3, -0.2, 0.1, 0.0];
    let o = ok(q(&serde_json::json!({ "state": state }).to_string()));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let action: Vec<f64> = serde_json::from_value(v["action"].clone()).unwrap();
    // The same action as `ttpi act` on the same policy.
    let mut act = ttpi()
        .args(["act", policy.to_str().unwrap()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    {
        use std::io::Write;
        let mut i = act.stdin.take().unwrap();
        writeln!(i, "{}", serde_json::to_string(&state).unwrap()).unwrap();
    }
    let want: Vec<f64> = serde_json::from_slice(&act.wait_with_output().unwrap().stdout).unwrap();
    assert_eq!(action, want);
    // Many states in one query.
    let o = ok(q(
        &serde_json::json!({ "states": [state, [0.0, 0.0, 0.0, 0.0]] }).to_string()
    ));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["actions"].as_array().unwrap().len(), 2, "{v}");
    assert_eq!(
        serde_json::from_value::<Vec<f64>>(v["actions"][0].clone()).unwrap(),
        want
    );
    // A bad query gets an error, and the server goes on.
    let o = q(r#"{"state":[1,2]}"#);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("\"error\""));
    ok(q(&serde_json::json!({ "state": state }).to_string()));
}

#[test]
fn without_workers_it_trains_in_process() {
    let want = reference(3);
    let d = dir("none");
    let out = d.join("p.json");
    let o = ok(finish(
        remote_train(&out, &free_endpoint(), "64", &[]),
        Duration::from_secs(120),
    ));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        err.matches("evaluating in process").count(),
        1,
        "logged once: {err}"
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 batches"));
    assert_eq!(std::fs::read(&out).unwrap(), want);
}

/// `ttpi train SYSTEM` with `sets`, in process or with the extra (cluster) flags.
fn train_system(system: &str, sets: &[&str], out: &Path, extra: &[&str]) -> Child {
    let mut args: Vec<String> = vec!["train".into(), system.into()];
    for s in sets {
        args.extend(["--set".to_string(), s.to_string()]);
    }
    args.extend(["--eval-episodes", "0", "--out"].map(String::from));
    args.push(out.to_str().unwrap().into());
    args.extend(extra.iter().map(|s| s.to_string()));
    ttpi()
        .args(args)
        .env("RUST_LOG", "warn,coordinator=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The small hard-move of [`HARD_MOVE`] as `key=value` strings, then `extra`.
fn hard_move_sets(extra: &[&'static str]) -> Vec<&'static str> {
    let mut v: Vec<&str> = HARD_MOVE.iter().copied().filter(|s| *s != "--set").collect();
    v.extend(extra);
    v
}

#[test]
fn every_training_mode_trains_on_workers() {
    // The recipes of cart-pole and pivoting (10-step held model, max backup over an
    // action table), stochastic hard-move (actuator failures) and the even-odd bond order,
    // on small grids: the policy of 2 workers is the in-process one, and the workers ran
    // the mode's kernel.
    let stochastic = hard_move_sets(&[
        "actuators=3",
        "fail_prob=0.2",
        "stochastic=true",
        "max_iterations=2",
    ]);
    // The even-odd bond order (fewer, larger requests) on workers, as in process.
    let even_odd = hard_move_sets(&["actuators=3", "bond_order=even-odd"]);
    // The training policy polished on V (hard-move(24)'s recipe), on workers.
    let polished = hard_move_sets(&["actuators=3", "train_lookahead=1"]);
    // With `--cross-on workers` too: the advantage crosses go as cross jobs, the value
    // crosses of a max backup or a polish stay here (their kernels in batches).
    let cases: [(&str, &[&str], &str, bool); 7] = [
        (
            "pivoting",
            &["state_nodes=10", "action_nodes=5", "value_updates=3"],
            "BackupMax",
            false,
        ),
        (
            "cart-pole",
            &["state_nodes=8", "value_updates=4", "max_iterations=1"],
            "BackupMax",
            false,
        ),
        ("hard-move", &stochastic, "AdvantageNoisy", false),
        ("hard-move", &even_odd, "Advantage", false),
        ("hard-move", &polished, "Polish", false),
        (
            "cart-pole",
            &["state_nodes=8", "value_updates=4", "max_iterations=1"],
            "Advantage, ",
            true,
        ),
        ("hard-move", &polished, "Advantage, ", true),
    ];
    for (c, (system, sets, kernel, cross_jobs)) in cases.into_iter().enumerate() {
        let d = dir(&format!("mode-{c}-{system}"));
        let local = d.join("local.json");
        ok(finish(
            train_system(system, sets, &local, &[]),
            Duration::from_secs(120),
        ));
        let ep = free_endpoint();
        let remote = d.join("remote.json");
        let flags = [
            "--workers",
            "zenoh",
            "--listen",
            &ep,
            "--min-workers",
            "2",
            "--batch-size",
            "64",
            "--cross-on",
            if cross_jobs { "workers" } else { "coordinator" },
        ];
        let coord = train_system(system, sets, &remote, &flags);
        let a = worker(&d, "ma", &ep);
        let b = worker(&d, "mb", &ep);
        let o = ok(finish(coord, Duration::from_secs(120)));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(stdout.contains("0 evaluated in process"), "{system}: {stdout}");
        assert!(
            std::fs::read(&remote).unwrap() == std::fs::read(&local).unwrap(),
            "{system}: the remote policy differs from the in-process one"
        );
        let logs = a.log() + &b.log();
        assert!(batches_in(&logs) > 0, "{system}: no batch remote");
        let mode_batches = logs.lines().filter(|l| l.contains(kernel)).count();
        assert!(mode_batches > 0, "{system}: no {kernel} batch on the workers");
    }
}

#[test]
fn a_silent_worker_does_not_stall_the_training() {
    // A worker stopped with SIGSTOP keeps its connection and its liveliness until the
    // lease runs out (10 s): its batches are hedged on the other worker instead of
    // awaited, and the policy is the in-process one.
    let want = reference(3);
    let d = dir("silent");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "8", &["--min-workers", "2"]);
    // Both slowed, so that the training (0.4 s with fast workers) is still sending the
    // victim batches when it stops: with the other at full speed the victim was stopped
    // holding none, and nothing needed hedging.
    let _a = slow_worker(&d, "qa", &ep, 3);
    let b = slow_worker(&d, "qb", &ep, 3);
    wait_until("the victim to evaluate", Duration::from_secs(60), || {
        batches_in(&b.log()) >= 5
    });
    let pid = b.child.id().to_string();
    let stopped = Command::new("kill").args(["-STOP", &pid]).status().unwrap();
    assert!(stopped.success());
    let t0 = Instant::now();
    let o = ok(finish(coord, Duration::from_secs(120)));
    eprintln!(
        "training finished {:.1} s after the worker was stopped",
        t0.elapsed().as_secs_f64()
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("hedging batch"), "{err}");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        want,
        "policy differs after a worker went silent"
    );
}

/// The worker running the cross jobs is stopped (SIGSTOP: it keeps its connection and its
/// liveliness for the whole 10 s lease): its load reports stop, so its cross job is
/// hedged on the other worker within a second, and the policy is the in-process one.
#[test]
fn a_silent_worker_does_not_stall_a_cross_job() {
    let want = reference(3);
    let d = dir("crosssilent");
    let ep = free_endpoint();
    let out = d.join("p.json");
    let coord = remote_train(&out, &ep, "64", &["--min-workers", "2", "--cross-on", "workers"]);
    // Replies held 200 ms, so that a job is in flight when the victim stops.
    let a = slow_worker(&d, "sa", &ep, 200);
    let _b = slow_worker(&d, "sb", &ep, 200);
    wait_until("the victim to run cross jobs", Duration::from_secs(60), || {
        cross_jobs_in(&a.log()) >= 2
    });
    let pid = a.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-STOP", &pid])
        .status()
        .unwrap()
        .success());
    let o = ok(finish(coord, Duration::from_secs(120)));
    let _ = Command::new("kill").args(["-CONT", &pid]).status();
    let err = plain(&String::from_utf8_lossy(&o.stderr));
    // Stopped with a job in flight, or given the next one (with its puts, at once) before
    // its silence shows: hedged.
    assert!(err.contains("hedging batch"), "{err}");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        want,
        "policy differs after a worker went silent"
    );
}

#[test]
fn a_resumed_run_reports_its_own_iterations() {
    let d = dir("resumed");
    let first = d.join("first.json");
    ok(finish(
        remote_train(&first, &free_endpoint(), "64", &["--set", "max_iterations=2"]),
        Duration::from_secs(120),
    ));
    let second = d.join("second.json");
    let ep = free_endpoint();
    let o = ok(ttpi()
        .args([
            "train",
            "hard-move",
            "--resume",
            first.to_str().unwrap(),
            "--set",
            "max_iterations=3",
        ])
        .args([
            "--eval-episodes",
            "0",
            "--workers",
            "zenoh",
            "--listen",
            &ep,
            "--out",
            second.to_str().unwrap(),
        ])
        .output()
        .unwrap());
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("3 iterations"), "{stdout}");
    assert!(
        stdout.contains("per iteration (1 iterations)"),
        "the dispatch line counts the checkpoint's: {stdout}"
    );
}
