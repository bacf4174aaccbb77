//! External dynamics end to end: the numpy pendulum of `python/` served over zenoh and
//! trained by `ttpi train external`, in process and on a worker, against the built-in
//! pendulum; and a faulty dynamics process (NaN, exception, wrong shape, hang, absent,
//! another spec) stopping training with one line.
//!
//! Needs Python 3 with eclipse-zenoh 1.10.2 and numpy: `TTPI_PYTHON` (CI sets it to its
//! venv), else `python3`. Without them the tests say so and skip, unless `TTPI_PYTHON` is
//! set, when they fail.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

use coordinator::policy_file::PolicyFile;

mod common;
use common::{finish, free_endpoint};

fn ttpi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ttpi"))
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("external").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The Python interpreter with zenoh and numpy, or None (the test skips).
fn python() -> Option<PathBuf> {
    let given = std::env::var_os("TTPI_PYTHON");
    let py = given
        .clone()
        .map(PathBuf::from)
        .unwrap_or_else(|| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import zenoh, numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    match (ok, given.is_some()) {
        (true, _) => Some(py),
        (false, true) => panic!("TTPI_PYTHON={} cannot import zenoh and numpy", py.display()),
        (false, false) => {
            eprintln!("skipped: python3 with eclipse-zenoh and numpy not found (set TTPI_PYTHON)");
            None
        }
    }
}

/// A child process killed when dropped (a failing test leaves nothing running).
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `script args..` with the repository's `python/` on the path.
fn serve_py(py: &Path, script: &str, args: &[&str], log: &Path) -> Proc {
    Proc(
        Command::new(py)
            .arg(repo().join("python").join(script))
            .args(args)
            .env("PYTHONPATH", repo().join("python"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .expect("python starts"),
    )
}

fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "ttpi failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn spec_file() -> PathBuf {
    repo().join("python/examples/pendulum.json")
}

fn train_external(spec: &Path, out: &Path, ep: &str, extra: &[&str]) -> Child {
    ttpi()
        .args(["train", "external", "--spec"])
        .arg(spec)
        .arg("--out")
        .arg(out)
        .args(["--listen", ep])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Max |a - b| over every grid node of V, relative to max |b|.
fn value_difference(a: &Path, b: &Path) -> f64 {
    let (a, b) = (PolicyFile::load(a).unwrap(), PolicyFile::load(b).unwrap());
    let (va, vb) = (&a.state.value, &b.state.value);
    let grids = va.grids.clone();
    assert_eq!(grids, vb.grids);
    let (mut diff, mut scale) = (0.0f64, 0.0f64);
    for i in 0..grids[0].len() {
        for j in 0..grids[1].len() {
            let x = [grids[0].node(i), grids[1].node(j)];
            let (p, q) = (va.eval(&x).unwrap(), vb.eval(&x).unwrap());
            diff = diff.max((p - q).abs());
            scale = scale.max(q.abs());
        }
    }
    diff / scale
}

#[test]
fn the_python_pendulum_trains_as_the_builtin_one() {
    let Some(py) = python() else { return };
    let d = dir("pendulum");
    let builtin = d.join("builtin.json");
    ok(ttpi()
        .args(["train", "pendulum", "--eval-episodes", "0", "--out"])
        .arg(&builtin)
        .output()
        .unwrap());
    let ep = free_endpoint();
    let _py = serve_py(
        &py,
        "examples/pendulum.py",
        &["--connect", &ep],
        &d.join("py.log"),
    );
    let out = d.join("external.json");
    // The protocol's 100 episodes, judged by the Python process's own success test.
    let stdout = ok(finish(
        train_external(&spec_file(), &out, &ep, &[]),
        Duration::from_secs(300),
    ));
    let row = stdout
        .lines()
        .find(|l| l.starts_with("external "))
        .unwrap_or_else(|| panic!("no evaluation: {stdout}"));
    assert!(row.contains(" 100 ") && row.contains("100.0%"), "{row}");
    let rel = value_difference(&out, &builtin);
    assert!(
        rel <= 1e-6,
        "V differs from the built-in pendulum's by {rel:e} (relative)"
    );
}

#[test]
fn a_worker_calls_the_same_process_and_gives_the_in_process_policy() {
    let Some(py) = python() else { return };
    let d = dir("remote");
    let few = ["--set", "max_iterations=2", "--eval-episodes", "0"];
    let (local, remote) = (d.join("local.json"), d.join("remote.json"));
    let ep = free_endpoint();
    let py1 = serve_py(
        &py,
        "examples/pendulum.py",
        &["--connect", &ep],
        &d.join("py1.log"),
    );
    ok(finish(
        train_external(&spec_file(), &local, &ep, &few),
        Duration::from_secs(300),
    ));
    drop(py1);
    let ep = free_endpoint();
    let _py = serve_py(
        &py,
        "examples/pendulum.py",
        &["--connect", &ep],
        &d.join("py2.log"),
    );
    let _w = Proc(
        ttpi()
            .args(["worker", "--id", "wx", "--threads", "1", "--connect", &ep])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut args = few.to_vec();
    args.extend(["--workers", "zenoh", "--min-workers", "1"]);
    let stdout = ok(finish(
        train_external(&spec_file(), &remote, &ep, &args),
        Duration::from_secs(300),
    ));
    assert!(stdout.contains("dispatch: "), "{stdout}");
    assert_eq!(std::fs::read(&remote).unwrap(), std::fs::read(&local).unwrap());
}

/// A small pendulum spec with a 1 s call timeout, named `faulty`.
fn faulty_spec(d: &Path) -> PathBuf {
    let text = std::fs::read_to_string(spec_file())
        .unwrap()
        .replace("pendulum-py", "faulty")
        .replace("\"nodes\": 100", "\"nodes\": 20")
        .replace("\"nodes\": 101", "\"nodes\": 11")
        .replace(
            "\"training\": {",
            "\"external\": {\"timeout_s\": 1}, \"training\": {",
        );
    let p = d.join("faulty.json");
    std::fs::write(&p, text).unwrap();
    p
}

/// Trains against `python/tests/faulty.py MODE`; returns the error line.
fn fails_with(py: &Path, mode: &str, spec: &Path, d: &Path) -> String {
    fails_on(py, mode, spec, d, false)
}

/// [`fails_with`], with `worker`: on a worker.
fn fails_on(py: &Path, mode: &str, spec: &Path, d: &Path, worker: bool) -> String {
    let ep = free_endpoint();
    let spec_arg = spec.to_str().unwrap();
    let _py = serve_py(
        py,
        "tests/faulty.py",
        &[mode, spec_arg, &ep],
        &d.join(format!("{mode}.log")),
    );
    let _w = worker.then(|| {
        Proc(
            ttpi()
                .args(["worker", "--id", "wf", "--threads", "1", "--connect", &ep])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    });
    let remote: &[&str] = if worker {
        &["--workers", "zenoh", "--min-workers", "1"]
    } else {
        &[]
    };
    let o = finish(
        train_external(&faulty_spec(d), &d.join(format!("{mode}.json")), &ep, remote),
        Duration::from_secs(120),
    );
    assert!(!o.status.success(), "{mode}: training went on");
    let stderr = String::from_utf8_lossy(&o.stderr);
    let line = stderr
        .lines()
        .rfind(|l| l.starts_with("error: "))
        .unwrap_or_else(|| panic!("{mode}: no error line: {stderr}"))
        .to_string();
    assert!(!stderr.contains("panicked"), "{stderr}");
    line
}

#[test]
fn a_faulty_step_stops_training_with_one_line() {
    let Some(py) = python() else { return };
    let d = dir("faulty");
    let spec = faulty_spec(&d);
    let cases = [
        ("nan", "next holds the non-finite value NaN at row 3, column 1"),
        ("raise", "ValueError: boom in the user's step"),
        ("shape", "step returned next states of shape ("),
        ("hang", "no answer on ttpi/dynamics/faulty/step within 1 s"),
    ];
    for (mode, want) in cases {
        let line = fails_with(&py, mode, &spec, &d);
        assert!(line.contains("system 'faulty', batch "), "{mode}: {line}");
        assert!(line.contains(want), "{mode}: {line}");
    }
    // Nobody serving: the spec query says so. Another spec served: refused.
    let none = d.join("none-spec.json");
    std::fs::write(
        &none,
        std::fs::read_to_string(&spec)
            .unwrap()
            .replace("\"timeout_s\": 1", "\"timeout_s\": 1, \"connect_s\": 1"),
    )
    .unwrap();
    let o = finish(
        train_external(&none, &d.join("none.json"), &free_endpoint(), &[]),
        Duration::from_secs(60),
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("no process answered on ttpi/dynamics/faulty/spec within 1 s"),
        "{stderr}"
    );
    let other = d.join("other.json");
    std::fs::write(
        &other,
        std::fs::read_to_string(&spec)
            .unwrap()
            .replace("\"nodes\": 11", "\"nodes\": 13"),
    )
    .unwrap();
    let line = fails_with(&py, "ok", &other, &d);
    assert!(line.contains("serves another spec (actions differs)"), "{line}");
    // On a worker: the worker's batches fail (re-dispatched, then evaluated here, where
    // the step fails again): one line, no hang.
    let line = fails_on(&py, "always", &spec, &d, true);
    assert!(
        line.contains("system 'faulty', batch ") && line.contains("ValueError: boom"),
        "{line}"
    );
}
