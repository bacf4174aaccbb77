//! End-to-end tests of the `ttpi` command: training beats the baseline, `act` agrees with
//! the library, training is deterministic, resuming continues exactly, bad input gives
//! one-line errors, and `plot` writes PNG files.
//!
//! Grids are small so each training takes well under a few seconds in a debug build, but
//! large enough that the trained policy truly beats the trivial baseline.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

use coordinator::policy::GreedyPolicy;
use coordinator::policy_file::PolicyFile;
use coordinator::run::{evaluate_policy, RunReport};
use coordinator::ttpi::acting_policy;
use tt::rng::Rng;
use worker::systems::build_system;

/// hard-move with 3 actuators on a 16-node state grid: 100 % success in ~0.3 s (debug).
const HARD_MOVE: &[&str] = &[
    "hard-move",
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
];

/// catch-point on 30 nodes per variable, 5 iterations: ~50 % success in ~6 s (debug);
/// with 8 nodes the policy never catches.
const CATCH_POINT: &[&str] = &[
    "catch-point",
    "--set",
    "state_nodes=30",
    "--set",
    "heading_nodes=30",
    "--set",
    "max_iterations=5",
];

fn ttpi(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_ttpi"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ttpi starts");
    {
        let mut pipe = child.stdin.take().expect("piped");
        if let Some(text) = stdin {
            pipe.write_all(text.as_bytes()).expect("stdin written");
        }
    }
    child.wait_with_output().expect("ttpi runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "ttpi failed: {}", stderr(&o));
    o
}

/// A fresh directory for one test.
fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Trains `spec` plus `extra` into `out` without the evaluation run.
fn train(spec: &[&str], extra: &[&str], out: &Path) {
    let mut args = vec!["train"];
    args.extend_from_slice(spec);
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--eval-episodes", "0", "--out", out.to_str().unwrap()]);
    ok(ttpi(&args, None));
}

/// The hard-move policy of [`HARD_MOVE`] with 6 iterations, trained once per test binary.
fn hard_move_policy() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let p = dir("shared").join("hard-move.json");
        train(HARD_MOVE, &["--set", "max_iterations=6"], &p);
        p
    })
}

fn eval_json(policy: &Path, baseline: bool) -> serde_json::Value {
    let mut args = vec!["eval", policy.to_str().unwrap(), "--episodes", "10", "--json"];
    if baseline {
        args.push("--baseline");
    }
    serde_json::from_str(stdout(&ok(ttpi(&args, None))).trim()).expect("one JSON object")
}

#[test]
fn trained_policies_beat_the_baseline() {
    let d = dir("beat");
    let cp = d.join("catch-point.json");
    train(CATCH_POINT, &[], &cp);
    for (policy, margin) in [(hard_move_policy(), 0.5), (cp.as_path(), 0.3)] {
        let (p, b) = (eval_json(policy, false), eval_json(policy, true));
        let (ps, bs) = (
            p["success_rate"].as_f64().unwrap(),
            b["success_rate"].as_f64().unwrap(),
        );
        assert!(
            ps >= bs + margin,
            "{}: policy {p} vs baseline {b}",
            policy.display()
        );
        let (pr, br) = (
            p["extras"]["return"].as_f64().unwrap(),
            b["extras"]["return"].as_f64().unwrap(),
        );
        assert!(pr > br, "{}: return {pr} <= baseline {br}", policy.display());
        assert_eq!(p["baseline"], false);
        assert_eq!(b["baseline"], true);
    }
}

#[test]
fn act_and_eval_agree_with_the_library() {
    let path = hard_move_policy();
    let f = PolicyFile::load(path).unwrap();
    let sys = build_system(&f.system, &f.params).unwrap();
    // The acting policy (TTGO, then hard-move's lookahead default) as the library builds it.
    let policy = acting_policy(&f.state, sys.as_ref(), &f.config).unwrap();
    // States inside the box and beyond it (the value function clamps).
    let mut rng = Rng::new(7);
    let states: Vec<Vec<f64>> = (0..25)
        .map(|_| (0..4).map(|_| rng.range(-1.2, 1.2)).collect())
        .collect();
    let mut input = String::new();
    for (k, s) in states.iter().enumerate() {
        input.push_str(&serde_json::to_string(s).unwrap());
        input.push('\n');
        if k == 2 {
            input.push_str("[0.1, 0.2\n"); // line 4: truncated
        }
        if k == 10 {
            input.push_str("[0.1, 0.2]\n"); // line 13: wrong length
        }
    }
    let o = ttpi(&["act", path.to_str().unwrap()], Some(&input));
    assert!(!o.status.success(), "bad lines must give a failing exit status");
    let err = stderr(&o);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 2, "{err}");
    assert!(lines[0].starts_with("error: line 4: not a JSON array"), "{err}");
    assert!(
        lines[1].starts_with("error: line 13: state has 2 values"),
        "{err}"
    );
    let got: Vec<Vec<f64>> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(got.len(), states.len(), "the stream goes on after a bad line");
    let flat: Vec<f64> = states.concat();
    let mut want = vec![0.0; states.len() * sys.action_dim()];
    policy.act(sys.as_ref(), &flat, &mut want).unwrap();
    for (k, a) in got.iter().enumerate() {
        assert_eq!(
            a.as_slice(),
            &want[k * sys.action_dim()..(k + 1) * sys.action_dim()],
            "state {k}"
        );
    }
    // Only good lines: success.
    let good = format!("{}\n", serde_json::to_string(&states[0]).unwrap());
    let o = ok(ttpi(&["act", path.to_str().unwrap()], Some(&good)));
    assert!(o.stderr.is_empty(), "{}", stderr(&o));

    // `eval` reports what the library's evaluation finds.
    let rep = evaluate_policy(sys.as_ref(), Some(&policy), 10, 0).unwrap();
    let e = eval_json(path, false);
    assert_eq!(e["success_rate"].as_f64().unwrap(), rep.success_rate);
    assert_eq!(e["mu"].as_f64().unwrap(), rep.mu);
    assert_eq!(e["extras"]["return"].as_f64().unwrap(), rep.extras["return"]);
}

/// `eval --set lookahead_hold=M` acts with the lookahead's trial actions held M steps:
/// the library's policy with that hold, and not the one-step one; out of bounds it is a
/// one-line error naming the key.
#[test]
fn the_lookahead_hold_reaches_the_acting_policy() {
    let path = hard_move_policy();
    let f = PolicyFile::load(path).unwrap();
    let sys = build_system(&f.system, &f.params).unwrap();
    let eval = |hold: &str| -> serde_json::Value {
        let p = path.to_str().unwrap();
        let args = [
            "eval",
            p,
            "--episodes",
            "10",
            "--json",
            "--set",
            "lookahead=1",
            "--set",
            hold,
        ];
        serde_json::from_str(stdout(&ok(ttpi(&args, None))).trim()).expect("one JSON object")
    };
    let library = |hold: usize| {
        let policy = GreedyPolicy::new(&f.state.advantage, sys.as_ref(), &f.config.policy_options())
            .unwrap()
            .with_lookahead(&f.state.value, 1, hold);
        evaluate_policy(sys.as_ref(), Some(&policy), 10, 0).unwrap()
    };
    let (held, one) = (eval("lookahead_hold=10"), eval("lookahead_hold=1"));
    for (e, rep) in [(&held, library(10)), (&one, library(1))] {
        assert_eq!(e["success_rate"].as_f64().unwrap(), rep.success_rate);
        assert_eq!(e["mu"].as_f64().unwrap(), rep.mu);
        assert_eq!(e["extras"]["return"].as_f64().unwrap(), rep.extras["return"]);
    }
    assert_ne!(
        held["extras"]["return"], one["extras"]["return"],
        "the hold changed nothing"
    );
    let o = ttpi(
        &["eval", path.to_str().unwrap(), "--set", "lookahead_hold=1001"],
        None,
    );
    assert_one_line_error(&o, "'lookahead_hold' = 1001 must be at most 1000");
}

#[test]
fn training_is_deterministic_across_runs_and_thread_counts() {
    let d = dir("determinism");
    let mut files = Vec::new();
    for (k, threads) in ["1", "1", "2", "2"].iter().enumerate() {
        let p = d.join(format!("p{k}.json"));
        let t = format!("threads={threads}");
        train(HARD_MOVE, &["--set", "max_iterations=3", "--set", &t], &p);
        files.push(std::fs::read(&p).unwrap());
        // Timings and the thread count live in the report, not the policy file.
        let r = RunReport::load(&RunReport::path_for(&p)).unwrap();
        assert_eq!(r.config.threads, threads.parse::<usize>().unwrap());
        assert_eq!(r.iterations.len(), 3);
        assert!(r.train_seconds > 0.0 && r.iterations.iter().all(|i| i.seconds_value > 0.0));
    }
    for (k, f) in files.iter().enumerate().skip(1) {
        assert!(f == &files[0], "policy file {k} differs from file 0");
    }
}

#[test]
fn resume_continues_exactly_where_the_checkpoint_stopped() {
    let d = dir("resume");
    let (one, resumed, straight) = (
        d.join("one.json"),
        d.join("resumed.json"),
        d.join("straight.json"),
    );
    train(HARD_MOVE, &["--set", "max_iterations=1"], &one);
    let first = RunReport::load(&RunReport::path_for(&one)).unwrap();
    let args = [
        "train",
        "hard-move",
        "--resume",
        one.to_str().unwrap(),
        "--set",
        "max_iterations=2",
        "--eval-episodes",
        "0",
        "--out",
        resumed.to_str().unwrap(),
    ];
    ok(ttpi(&args, None));
    let f = PolicyFile::load(&resumed).unwrap();
    assert_eq!(f.state.history.len(), 2);
    assert_eq!(f.config.max_iterations, 2);
    assert_eq!(f.params["actuators"], "3", "the checkpoint's parameters are kept");
    let rep = RunReport::load(&RunReport::path_for(&resumed)).unwrap();
    assert_eq!(rep.iterations[0].seconds_value, first.iterations[0].seconds_value);
    assert!(rep.train_seconds > first.train_seconds);
    // The same as training 2 iterations in one go, byte for byte.
    train(HARD_MOVE, &["--set", "max_iterations=2"], &straight);
    assert!(std::fs::read(&resumed).unwrap() == std::fs::read(&straight).unwrap());
    // A checkpoint for another system is refused.
    let o = ttpi(&["train", "catch-point", "--resume", one.to_str().unwrap()], None);
    assert_one_line_error(&o, "is for system 'hard-move'");
}

/// `--checkpoint-every 3600`: no checkpoint before the end, but Ctrl-C (SIGINT) writes
/// the last completed iteration, exits 130, and a resume of it gives the straight run.
#[test]
fn an_interrupted_run_writes_its_last_iteration_and_resumes_exactly() {
    use std::io::BufRead;
    let d = dir("interrupt");
    let (cut, resumed, straight) = (
        d.join("cut.json"),
        d.join("resumed.json"),
        d.join("straight.json"),
    );
    let long = ["--set", "max_iterations=60"];
    let mut args = vec!["train"];
    args.extend_from_slice(HARD_MOVE);
    args.extend_from_slice(&long);
    args.extend_from_slice(&[
        "--eval-episodes",
        "0",
        "--checkpoint-every",
        "3600",
        "--out",
        cut.to_str().unwrap(),
    ]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_ttpi"))
        .args(&args)
        .env("RUST_LOG", "coordinator=info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ttpi starts");
    let mut log = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    while !line.contains("policy iteration done") {
        line.clear();
        assert!(
            log.read_line(&mut line).unwrap() > 0,
            "ttpi ended before an iteration"
        );
    }
    assert!(!cut.exists(), "a checkpoint before the interval");
    // SAFETY: a signal to our own child, which has not been waited for.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut log, &mut rest).unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{rest}");
    assert!(rest.contains("interrupted: checkpoint of"), "{rest}");
    let n = PolicyFile::load(&cut).unwrap().state.history.len();
    assert!((1..60).contains(&n), "{n} iterations in the checkpoint");
    let report = RunReport::load(&RunReport::path_for(&cut)).unwrap();
    assert_eq!(report.iterations.len(), n, "the report is the checkpoint's");
    let resume = [
        "train",
        "hard-move",
        "--resume",
        cut.to_str().unwrap(),
        "--eval-episodes",
        "0",
    ];
    ok(ttpi(
        &[&resume[..], &["--out", resumed.to_str().unwrap()]].concat(),
        None,
    ));
    train(HARD_MOVE, &long, &straight);
    assert!(std::fs::read(&resumed).unwrap() == std::fs::read(&straight).unwrap());
    // A negative interval is refused in one line.
    let o = ttpi(&["train", "hard-move", "--checkpoint-every=-1"], None);
    assert_one_line_error(&o, "--checkpoint-every -1 is not a number of seconds");
    // A sweep refuses it before any job starts.
    let out_dir = d.join("sweep");
    let sweep = [
        "sweep",
        "hard-move",
        "--grid",
        "actuators=3",
        "--checkpoint-every=-1",
    ];
    let o = ttpi(
        &[&sweep[..], &["--out-dir", out_dir.to_str().unwrap()]].concat(),
        None,
    );
    assert_one_line_error(&o, "--checkpoint-every -1 is not a number of seconds");
    assert!(!out_dir.exists(), "the sweep started");
}

fn assert_one_line_error(o: &Output, needle: &str) {
    let err = stderr(o);
    assert!(!o.status.success(), "expected a failure, stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(needle), "'{needle}' not in: {err}");
}

#[test]
fn bad_input_gives_one_line_errors() {
    let d = dir("bad");
    let out = d.join("never.json");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["nope"], "unknown system 'nope'"),
        (vec!["hard-move", "--set", "speed=1"], "unknown parameter 'speed'"),
        (vec!["hard-move", "--set", "max_iterations=abc"], "max_iterations"),
        (vec!["hard-move", "--set", "actuators=four"], "not an integer"),
        (vec!["hard-move", "--set", "value_tol=2"], "value_tol"),
        (vec!["hard-move", "--set", "actuators=99"], "actuators"),
        (
            vec!["hard-move", "--set", "actuators"],
            "not of the form key=value",
        ),
    ] {
        let mut a = vec!["train"];
        a.extend(args);
        a.extend(["--out", out]);
        assert_one_line_error(&ttpi(&a, None), needle);
    }
    assert!(!Path::new(out).exists());

    let policy = hard_move_policy().to_str().unwrap();
    let o = ttpi(&["act", policy], Some("[0.1, 0.2, 0.3]\n"));
    assert_one_line_error(&o, "line 1: state has 3 values, hard-move expects 4");
    assert!(o.stdout.is_empty());

    let garbage = d.join("garbage.json");
    std::fs::write(&garbage, "{\"format\": \"ttpi-policy\", \"version\": 1").unwrap();
    let truncated = d.join("truncated.json");
    let bytes = std::fs::read(hard_move_policy()).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let wrong_format = d.join("wrong-format.json");
    let text = String::from_utf8(bytes)
        .unwrap()
        .replacen("ttpi-policy", "other", 1);
    std::fs::write(&wrong_format, text).unwrap();
    let missing = d.join("missing.json");
    for (p, needle) in [
        (&garbage, "is not a ttpi policy file"),
        (&truncated, "is not a ttpi policy file"),
        (&wrong_format, "format 'other'"),
        (&missing, "reading"),
    ] {
        let p = p.to_str().unwrap();
        for cmd in ["eval", "act", "inspect"] {
            assert_one_line_error(&ttpi(&[cmd, p], Some("")), needle);
        }
        assert_one_line_error(&ttpi(&["plot", p, "--out", d.to_str().unwrap()], None), needle);
    }
    // plot into a path that is a file.
    assert_one_line_error(
        &ttpi(&["plot", policy, "--out", garbage.to_str().unwrap()], None),
        "is not a directory",
    );
    assert_one_line_error(&ttpi(&["bench", "--systems", "nope"], None), "no benchmark case");
    for (args, needle) in [
        (vec!["--case", "nosuch"], "no noise case matches --case nosuch"),
        (vec!["--episodes", "0"], "--episodes must be at least 1"),
        (vec!["--set", "stochastic=true"], "sets 'stochastic' itself"),
    ] {
        let mut a = vec!["bench", "--stochastic"];
        a.extend(args);
        assert_one_line_error(&ttpi(&a, None), needle);
    }
}

#[test]
fn plot_writes_the_png_files() {
    let d = dir("plot").join("nested").join("figures");
    let o = ok(ttpi(
        &[
            "plot",
            hard_move_policy().to_str().unwrap(),
            "--out",
            d.to_str().unwrap(),
        ],
        None,
    ));
    for name in ["value.png", "rollouts.png", "ranks.png", "residual.png"] {
        let p = d.join(name);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{name} is not a PNG");
        assert!(bytes.len() > 5000, "{name} is only {} bytes", bytes.len());
        assert!(stdout(&o).contains(name));
    }
}

#[test]
fn bench_reports_one_json_row_per_case() {
    // The real settings are far too slow for a debug test: shrink every case.
    let mut args = vec!["bench", "--systems", "hard-move", "--runs", "2", "--json"];
    for s in [
        "actuators=3",
        "state_nodes=12",
        "pos_nodes=13",
        "acc_nodes=9",
        "holdout=50",
        "max_iterations=3",
    ] {
        args.extend(["--set", s]);
    }
    let o = ok(ttpi(&args, None));
    let rows: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 6, "six hard-move cases");
    for r in &rows {
        assert_eq!(r["system"], "hard-move");
        assert_eq!(r["runs"], 2);
        assert_eq!(r["iterations"], 3);
        assert!(r["params"].as_str().unwrap().contains("actuators=3"));
        assert_eq!(r["train_seconds_runs"].as_array().unwrap().len(), 2);
        let total = r["train_seconds"].as_f64().unwrap();
        let phases: f64 = ["seconds_value", "seconds_advantage", "seconds_policy"]
            .iter()
            .map(|k| r[k].as_f64().unwrap())
            .sum();
        assert!(
            phases > 0.0 && phases <= total,
            "phases {phases} vs total {total}"
        );
        let dynamics = r["seconds_dynamics"].as_f64().unwrap();
        assert!(dynamics > 0.0, "dynamics time {dynamics}");
        assert!(r["value_rank"].as_u64().unwrap() >= 1);
        let act = r["act_us"].as_f64().unwrap();
        assert!(act > 0.0 && act < 1e6, "one-state acting {act} us");
        let s = r["success_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&s));
    }
}

#[test]
fn config_precedence_system_defaults_then_file_then_set() {
    let d = dir("precedence");
    let tiny = [
        "hard-move",
        "--set",
        "actuators=3",
        "--set",
        "state_nodes=8",
        "--set",
        "acc_nodes=8",
        "--set",
        "max_iterations=1",
        "--set",
        "holdout=50",
    ];
    let p = d.join("defaults.json");
    train(&tiny, &[], &p);
    let c = PolicyFile::load(&p).unwrap().config;
    // hard-move's own training defaults over the generic ones.
    assert_eq!((c.value_tol, c.value_updates), (1e-3, 3));
    let toml = d.join("c.toml");
    std::fs::write(&toml, "value_tol = 0.002\nbeam = 4\n").unwrap();
    let p = d.join("file.json");
    train(
        &tiny,
        &["--config", toml.to_str().unwrap(), "--set", "beam=6"],
        &p,
    );
    let c = PolicyFile::load(&p).unwrap().config;
    assert_eq!((c.value_tol, c.beam, c.value_updates), (0.002, 6, 3));
    std::fs::write(&toml, "bogus = 1\n").unwrap();
    let mut args = vec!["train"];
    args.extend(tiny);
    args.extend(["--config", toml.to_str().unwrap()]);
    assert_one_line_error(&ttpi(&args, None), "unknown key 'bogus'");
}

#[test]
fn policy_bench_measures_every_phase() {
    let p = hard_move_policy();
    let o = ok(ttpi(
        &[
            "policy-bench",
            p.to_str().unwrap(),
            "--queries",
            "10",
            "--load-states",
            "8",
            "--load-clients",
            "1",
            "--behind-bytes",
            "20000000",
            "--json",
        ],
        None,
    ));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim().lines().last().unwrap()).unwrap();
    for phase in ["loopback_json_query_us", "under_load", "behind_big_query"] {
        assert!(!v[phase].is_null(), "{phase} missing: {v}");
    }
    assert!(
        v["under_load"]["one_state_query_us"]["p99"].as_f64().unwrap() > 0.0,
        "{v}"
    );
    let too_big = ttpi(
        &[
            "policy-bench",
            p.to_str().unwrap(),
            "--behind-bytes",
            "99999999999",
        ],
        None,
    );
    assert_one_line_error(&too_big, "--behind-bytes");
    // Acting keys only: a training hyperparameter or a bad value is refused, for serve too.
    for cmd in ["policy-bench", "serve"] {
        for (set, needle) in [
            ("max_rank=3", "'max_rank' is not one"),
            ("advantage_round=2", "advantage_round"),
        ] {
            let o = ttpi(&[cmd, p.to_str().unwrap(), "--set", set], None);
            assert_one_line_error(&o, needle);
        }
    }
    let rounded = ok(ttpi(
        &[
            "policy-bench",
            p.to_str().unwrap(),
            "--queries",
            "10",
            "--load-states",
            "0",
            "--behind-bytes",
            "0",
            "--set",
            "advantage_round=1e-3",
            "--json",
        ],
        None,
    ));
    let r: serde_json::Value = serde_json::from_str(stdout(&rounded).trim().lines().last().unwrap()).unwrap();
    assert!(!r["loopback_json_query_us"].is_null(), "{r}");
    // 20 MB is over the server's default 16 MiB cap: refused from its length.
    let reply = v["behind_big_query"]["big_query_reply"].as_str().unwrap();
    assert!(reply.contains("over the server's cap"), "{reply}");
}
