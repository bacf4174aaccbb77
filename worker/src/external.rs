//! External dynamics: a system whose step is answered by another process over zenoh.
//!
//! The system `external` is a [`SystemSpec`] (its one parameter, `spec`, is the spec's
//! JSON text, so the spec travels with a job to the workers and is kept in the policy
//! file) paired with [`ZenohDynamics`]: each batched step is one `StepQuery` frame on
//! `ttpi/dynamics/<name>/step`, answered by a `StepReply` (see `proto`'s crate docs; the
//! `python/` package in the repository is such a process, in numpy). Batches larger than
//! the spec's `external.max_rows` are split. When the spec's success rule is `external`,
//! each evaluation episode is judged by an `EpisodeQuery` on `.../episode`.
//!
//! Building the system asks `.../spec` for the spec the process serves (waiting up to the
//! spec's `connect_s` for one to appear) and refuses a different one, so a worker never
//! trains a system against dynamics of another shape.
//!
//! A call that fails (no answer within `timeout_s`, an `Error` frame from the process's
//! exception, a reply of the wrong shape or with a non-finite entry) is kept as the
//! system's [`System::failure`], naming the system, the batch and (for a bad entry) the
//! first bad row; the rows of that call and of every later one are NaN and cost no
//! round trip. Every kernel caller checks the failure after a batch, so training stops
//! with that one line instead of learning from it.
//!
//! The process's zenoh session: the one [`provide_session`] was given (a worker's, a
//! coordinator's pool), else one opened on first use from the configuration
//! [`set_session_config`] was given (the `ttpi` command line's endpoint flags).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use proto::{Array2, EpisodeQuery, Message, StepQuery};
use zenoh::Wait;

use crate::spec::{Dynamics, SpecSystem, SuccessRule, SystemSpec};
use crate::system::{EpisodeMonitor, EpisodeOutcome, ParamSpec, Params, System, SystemError};

static SESSION: OnceLock<zenoh::Session> = OnceLock::new();
static CONFIG: Mutex<Option<zenoh::Config>> = Mutex::new(None);

/// Gives external systems this process's session (a worker's or a pool's). The first
/// one given is kept.
pub fn provide_session(session: zenoh::Session) {
    let _ = SESSION.set(session);
}

/// The configuration of the session opened on first use when none was provided.
pub fn set_session_config(config: zenoh::Config) {
    *CONFIG.lock().unwrap_or_else(|e| e.into_inner()) = Some(config);
}

/// [`set_session_config`] with the default endpoint: listen on `tcp/127.0.0.1:7447`, where
/// the Python package connects by default (what `ttpi eval`, `act`, `plot` and `serve` of
/// an external system's policy use). Errors only on a bad built-in configuration.
pub fn use_default_session() -> Result<(), String> {
    let cfg = crate::net::NetArgs::default().config(None, &["tcp/127.0.0.1:7447"], &[])?;
    set_session_config(cfg);
    Ok(())
}

fn session() -> Result<zenoh::Session, SystemError> {
    if let Some(s) = SESSION.get() {
        return Ok(s.clone());
    }
    let config = CONFIG
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take()
        .ok_or_else(|| {
            SystemError("external dynamics need a zenoh session, and this command opens none".into())
        })?;
    let s = zenoh::open(config)
        .wait()
        .map_err(|e| SystemError(format!("external dynamics: cannot open the zenoh session: {e}")))?;
    Ok(SESSION.get_or_init(|| s).clone())
}

/// The `--set` keys of `external`: the spec.
pub fn specs() -> Vec<ParamSpec> {
    vec![ParamSpec::text(
        "spec",
        "",
        "the system spec, JSON (`ttpi train external --spec FILE` reads it from FILE)",
    )]
}

/// Builds `external` from its spec: checks the spec, opens or reuses the session and
/// waits for the process serving it (see the module docs).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    let text = p.text("spec");
    if text.is_empty() {
        return Err(SystemError(
            "needs its spec: `ttpi train external --spec FILE` (JSON, see worker::spec)".into(),
        ));
    }
    let spec = SystemSpec::from_json(text)?;
    let dynamics = ZenohDynamics::connect(&spec, session()?)?;
    Ok(Box::new(SpecSystem::new(spec, dynamics)?))
}

/// The calls to the external process (shared with the episode monitors it hands out).
struct Link {
    name: String,
    session: zenoh::Session,
    step_key: String,
    episode_key: String,
    timeout: Duration,
    state_dim: usize,
    action_dim: usize,
    batches: AtomicU64,
    failure: Mutex<Option<String>>,
}

/// The dynamics of an external system: zenoh queries to its process.
pub struct ZenohDynamics {
    link: Arc<Link>,
    max_rows: usize,
    judged: bool,
}

impl ZenohDynamics {
    /// Connects to the process serving `spec` (waiting up to its timeout) and checks it
    /// serves the same spec.
    pub fn connect(spec: &SystemSpec, session: zenoh::Session) -> Result<Self, SystemError> {
        let ext = spec.external.clone().unwrap_or_default();
        let (step_key, spec_key, episode_key) = proto::keys::dynamics(&spec.name)
            .map_err(|e| SystemError(format!("system spec '{}': {e}", spec.name)))?;
        let timeout = Duration::from_secs_f64(ext.timeout_s);
        let served = ask_spec(&session, &spec_key, Duration::from_secs_f64(ext.connect_s))?;
        let theirs = SystemSpec::from_json(&served)
            .map_err(|e| SystemError(format!("the process on {spec_key} serves a bad spec: {e}")))?;
        if let Some(field) = first_difference(spec, &theirs) {
            return Err(SystemError(format!(
                "the process on {spec_key} serves another spec ({field} differs)"
            )));
        }
        Ok(ZenohDynamics {
            link: Arc::new(Link {
                name: spec.name.clone(),
                session,
                step_key,
                episode_key,
                timeout,
                state_dim: spec.states.len(),
                action_dim: spec.actions.len(),
                batches: AtomicU64::new(0),
                failure: Mutex::new(None),
            }),
            max_rows: ext.max_rows,
            judged: spec.protocol.success == SuccessRule::External,
        })
    }
}

/// One query on `key` (with `payload`), waiting up to `timeout`: the first reply's bytes,
/// `Ok(None)` when nobody answered in time, `Err` for a query that could not be sent or an
/// error reply.
fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
) -> Result<Option<Vec<u8>>, String> {
    let get = session.get(key).timeout(timeout);
    let get = match payload {
        Some(p) => get.payload(p),
        None => get,
    };
    let replies = get.wait().map_err(|e| format!("query {key}: {e}"))?;
    let Ok(reply) = replies.recv() else {
        return Ok(None);
    };
    match reply.result() {
        Ok(s) => Ok(Some(s.payload().to_bytes().into_owned())),
        // zenoh answers a query nobody replied to in time with an error "Timeout".
        Err(e) if &*e.payload().to_bytes() == b"Timeout" => Ok(None),
        Err(e) => Err(format!(
            "error reply: {}",
            String::from_utf8_lossy(&e.payload().to_bytes())
        )),
    }
}

/// The spec text served on `key`, waiting up to `timeout` for a process to answer.
fn ask_spec(session: &zenoh::Session, key: &str, timeout: Duration) -> Result<String, SystemError> {
    let t0 = Instant::now();
    loop {
        let left = timeout
            .saturating_sub(t0.elapsed())
            .max(Duration::from_millis(100));
        if let Some(bytes) = ask(session, key, None, left).map_err(|e| SystemError(format!("{key}: {e}")))? {
            return String::from_utf8(bytes)
                .map_err(|_| SystemError(format!("the spec on {key} is not UTF-8")));
        }
        if t0.elapsed() >= timeout {
            return Err(SystemError(format!(
                "no process answered on {key} within {:.0} s (is the dynamics process running and connected?)",
                timeout.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The first field in which two specs differ (the `external` settings may).
fn first_difference(a: &SystemSpec, b: &SystemSpec) -> Option<&'static str> {
    [
        ("name", a.name == b.name),
        ("dt", a.dt == b.dt),
        ("gamma", a.gamma == b.gamma),
        ("states", a.states == b.states),
        ("actions", a.actions == b.actions),
        ("protocol", a.protocol == b.protocol),
        ("training", a.training == b.training),
    ]
    .into_iter()
    .find(|(_, same)| !same)
    .map(|(f, _)| f)
}

impl Link {
    fn failed(&self) -> bool {
        self.failure.lock().map_or(true, |f| f.is_some())
    }

    fn fail(&self, why: String) {
        if let Ok(mut f) = self.failure.lock() {
            f.get_or_insert(why);
        }
    }

    /// One query on `key`; the decoded reply frame.
    fn call(&self, key: &str, msg: &Message) -> Result<Message, String> {
        let frame = proto::encode(msg).map_err(|e| format!("encoding the query: {e}"))?;
        let bytes = ask(&self.session, key, Some(frame), self.timeout)?.ok_or_else(|| {
            format!(
                "no answer on {key} within {:.0} s (is the dynamics process running and connected?)",
                self.timeout.as_secs_f64()
            )
        })?;
        match proto::decode(&bytes).map_err(|e| format!("bad reply: {e}"))? {
            Message::Error(e) => Err(format!("the process failed: {}", e.message)),
            m => Ok(m),
        }
    }

    /// One step call of `n` rows into `next` and `reward`.
    fn step(
        &self,
        states: &[f64],
        actions: &[f64],
        next: &mut [f64],
        reward: &mut [f64],
    ) -> Result<(), String> {
        let (n, ds, da) = (reward.len(), self.state_dim, self.action_dim);
        let batch = self.batches.fetch_add(1, Ordering::Relaxed);
        let mut query = || -> Result<(), String> {
            let arr = |c, v: &[f64]| Array2::new(n, c, v.to_vec()).map_err(|e| e.to_string());
            let q = Message::StepQuery(StepQuery {
                batch,
                states: arr(ds, states)?,
                actions: arr(da, actions)?,
            });
            match self.call(&self.step_key, &q)? {
                Message::StepReply(r) if r.batch == batch && r.next.rows() == n && r.next.cols() == ds => {
                    next.copy_from_slice(r.next.data());
                    reward.copy_from_slice(r.reward.data());
                    Ok(())
                }
                Message::StepReply(r) => Err(format!(
                    "the reply (batch {}) has {} rows of {} state variables, expected {n} of {ds}",
                    r.batch,
                    r.next.rows(),
                    r.next.cols()
                )),
                m => Err(format!("unexpected reply: {}", proto::codec::kind_name(&m))),
            }
        };
        let rows = if n == 1 { "row" } else { "rows" };
        query().map_err(|e| format!("system '{}', batch {batch} ({n} {rows}): {e}", self.name))
    }
}

impl Dynamics for ZenohDynamics {
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        let (ds, da, rows) = (self.link.state_dim, self.link.action_dim, self.max_rows);
        for (k, r) in reward.chunks_mut(rows).enumerate() {
            let p0 = k * rows;
            let (s, a) = (
                &states[p0 * ds..(p0 + r.len()) * ds],
                &actions[p0 * da..(p0 + r.len()) * da],
            );
            let nx = &mut next[p0 * ds..(p0 + r.len()) * ds];
            if self.link.failed() {
                nx.fill(f64::NAN);
                r.fill(f64::NAN);
                continue;
            }
            if let Err(e) = self.link.step(s, a, nx, r) {
                tracing::error!("{e}");
                self.link.fail(e);
                nx.fill(f64::NAN);
                r.fill(f64::NAN);
            }
        }
    }
    fn monitor(&self, s0: &[f64]) -> Option<Box<dyn EpisodeMonitor>> {
        self.judged.then(|| {
            Box::new(Judged {
                link: self.link.clone(),
                states: s0.to_vec(),
                actions: Vec::new(),
                steps: 0,
                verdict: Mutex::new(None),
            }) as Box<dyn EpisodeMonitor>
        })
    }
    fn failure(&self) -> Option<String> {
        self.link.failure.lock().ok().and_then(|f| f.clone())
    }
    fn step_rows(&self) -> Option<usize> {
        Some(self.max_rows)
    }
}

/// An episode judged by the external process (success rule `external`): it runs the
/// whole horizon and is sent, once, when its outcome is asked for.
struct Judged {
    link: Arc<Link>,
    states: Vec<f64>,
    actions: Vec<f64>,
    steps: usize,
    verdict: Mutex<Option<EpisodeOutcome>>,
}

impl EpisodeMonitor for Judged {
    fn observe(&mut self, _state: &[f64], action: &[f64], next: &[f64]) -> bool {
        self.steps += 1;
        self.actions.extend_from_slice(action);
        self.states.extend_from_slice(next);
        false
    }
    fn outcome(&self) -> EpisodeOutcome {
        let mut verdict = self.verdict.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(v) = verdict.as_ref() {
            return v.clone();
        }
        let failed = EpisodeOutcome {
            success: false,
            mu: None,
            steps: self.steps,
            extras: Default::default(),
        };
        let (ds, da) = (self.link.state_dim, self.link.action_dim);
        let ask = || -> Result<EpisodeOutcome, String> {
            let q = Message::EpisodeQuery(EpisodeQuery {
                states: Array2::new(self.steps + 1, ds, self.states.clone()).map_err(|e| e.to_string())?,
                actions: Array2::new(self.steps, da, self.actions.clone()).map_err(|e| e.to_string())?,
            });
            match self.link.call(&self.link.episode_key, &q)? {
                Message::EpisodeReply(r) => Ok(EpisodeOutcome {
                    success: r.success,
                    mu: r.mu,
                    ..failed.clone()
                }),
                m => Err(format!("unexpected reply: {}", proto::codec::kind_name(&m))),
            }
        };
        let out = if self.link.failed() {
            failed
        } else {
            match ask() {
                Ok(o) => o,
                Err(e) => {
                    let e = format!("system '{}', episode verdict: {e}", self.link.name);
                    tracing::error!("{e}");
                    self.link.fail(e);
                    failed
                }
            }
        };
        *verdict = Some(out.clone());
        out
    }
}
