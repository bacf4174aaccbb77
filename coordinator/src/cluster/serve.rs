//! Serving a trained policy on `ttpi/policy/<name>` (zenoh queryable).
//!
//! Requests, told apart by their first byte:
//! - JSON `{"state": [..]}` -> `{"action": [..]}`;
//! - JSON `{"states": [[..], ..]}` -> `{"actions": [[..], ..]}` (many states, one query);
//! - a binary `PolicyQuery` frame (states `n x state_dim`) -> a `PolicyReply` frame.
//!
//! A bad request gets `{"error": ".."}` (JSON) or an `Error` frame (binary) and the server
//! goes on. States must have the system's dimension and be finite.
//!
//! Bounds ([`ServeLimits`], `ttpi serve --max-query-bytes --max-states`): a payload over
//! the byte cap is refused from its length alone, before it is copied or parsed; JSON is
//! read by a typed parser straight into one f64 buffer that stops at the state cap
//! ([`proto::decode_policy_json_states`]), so a query costs at most its payload plus
//! `8 * state_dim * max_states` bytes.
//!
//! Concurrency: each query is answered in its own task. Queries of at most one TTGO
//! chunk (64 states) are answered on the runtime's threads, outside the rayon pool;
//! larger ones go to the blocking pool, at most [`ServeLimits::max_large`] at once (more
//! are refused as busy), so a one-state query never waits behind another client's large
//! one.

use std::sync::Arc;
use std::time::Duration;

use proto::{Array2, ErrorCode, ErrorReply, Limits, Message, PolicyReply, PolicyRequest};
use tokio::sync::Semaphore;
use worker::policy::GreedyPolicy;
use worker::System;

/// Default cap on the states of one query.
pub const MAX_STATES: usize = 1 << 16;
/// Default cap on the bytes of one query payload.
pub const MAX_QUERY_BYTES: usize = 16 << 20;
/// Default number of large queries answered at once.
pub const MAX_LARGE: usize = 2;
/// Queries of at most this many bytes are parsed on the runtime's threads.
const SMALL_QUERY_BYTES: usize = 4096;
/// Queries of at most this many states are answered on the runtime's threads (one TTGO
/// chunk: `GreedyPolicy::act` then stays on the calling thread, out of the rayon pool).
const INLINE_STATES: usize = 64;

/// The bounds of a policy server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServeLimits {
    /// Most bytes in one query payload (JSON or binary); larger ones are refused unread.
    pub max_query_bytes: usize,
    /// Most states in one query.
    pub max_states: usize,
    /// Large queries (over 4 KiB) answered at once; more are refused as busy.
    pub max_large: usize,
}

impl Default for ServeLimits {
    fn default() -> Self {
        ServeLimits {
            max_query_bytes: MAX_QUERY_BYTES,
            max_states: MAX_STATES,
            max_large: MAX_LARGE,
        }
    }
}

/// A policy ready to answer queries.
pub struct PolicyServer {
    pub policy: GreedyPolicy,
    /// The system the policy acts on (its box guard steps it).
    pub sys: Box<dyn System>,
    pub state_dim: usize,
    serve: ServeLimits,
    limits: Limits,
}

impl PolicyServer {
    /// Wraps `policy`, a policy of `sys`, with the default [`ServeLimits`].
    pub fn new(policy: GreedyPolicy, sys: Box<dyn System>) -> Self {
        Self::bounded(policy, sys, ServeLimits::default())
    }

    /// Wraps `policy` with the bounds `serve`.
    pub fn bounded(policy: GreedyPolicy, sys: Box<dyn System>, serve: ServeLimits) -> Self {
        let limits = Limits {
            max_payload: serve.max_query_bytes,
            max_points: serve.max_states,
            ..Limits::default()
        };
        PolicyServer {
            policy,
            state_dim: sys.state_dim(),
            sys,
            serve,
            limits,
        }
    }

    /// The same server under the bounds `serve`.
    pub fn with_limits(self, serve: ServeLimits) -> Self {
        Self::bounded(self.policy, self.sys, serve)
    }

    /// The bounds in force.
    pub fn limits(&self) -> ServeLimits {
        self.serve
    }

    fn act(&self, states: &[f64]) -> Result<Vec<f64>, String> {
        let ds = self.state_dim;
        if states.is_empty() || !states.len().is_multiple_of(ds) {
            return Err(format!(
                "states of {ds} values expected, got {} values",
                states.len()
            ));
        }
        let n = states.len() / ds;
        if n > self.serve.max_states {
            return Err(format!(
                "{n} states in one query, at most {}",
                self.serve.max_states
            ));
        }
        if states.iter().any(|x| !x.is_finite()) {
            return Err("a state has a non-finite value".into());
        }
        let mut a = vec![0.0; n * self.policy.action_dim()];
        self.policy
            .act(self.sys.as_ref(), states, &mut a)
            .map_err(|e| format!("policy: {e}"))?;
        if let Some(k) = a.iter().position(|x| !x.is_finite()) {
            return Err(format!(
                "state {} gives a non-finite action: it is outside the policy's range",
                k / self.policy.action_dim().max(1)
            ));
        }
        Ok(a)
    }

    /// The reply to a query of `len` bytes that is refused unread, or `None`.
    /// `binary`: the payload starts like a frame. O(1).
    pub fn refuse_unread(&self, len: usize, binary: bool) -> Option<Vec<u8>> {
        (len > self.serve.max_query_bytes).then(|| {
            let msg = format!(
                "query of {len} bytes, over the server's cap of {} bytes",
                self.serve.max_query_bytes
            );
            if binary {
                error_frame(ErrorCode::Malformed, &msg)
            } else {
                proto::encode_policy_json_error(&msg)
            }
        })
    }

    /// Answers one request payload. Never panics. O(states * TTGO cost); memory: the
    /// states and actions only.
    pub fn answer(&self, payload: &[u8]) -> Vec<u8> {
        match self.parse(payload) {
            Ok(q) => self.finish(q),
            Err(reply) => reply,
        }
    }

    /// Reads a request: its states, or the error reply. O(len).
    pub fn parse(&self, payload: &[u8]) -> Result<Query, Vec<u8>> {
        let first = payload.iter().copied().find(|b| !b.is_ascii_whitespace());
        let binary = first == Some(proto::MAGIC[0]);
        if let Some(r) = self.refuse_unread(payload.len(), binary) {
            return Err(r);
        }
        if binary {
            return match proto::decode_policy_request(payload, &self.limits) {
                Ok(PolicyRequest::Binary(states)) => Ok(Query {
                    rows: states.rows(),
                    states: states.into_data(),
                    form: Form::Binary,
                }),
                Ok(PolicyRequest::Json(_)) => Err(error_frame(ErrorCode::Malformed, "unexpected JSON")),
                Err(e) => Err(error_frame(
                    if matches!(e, proto::ProtoError::Version { .. }) {
                        ErrorCode::Version
                    } else {
                        ErrorCode::Malformed
                    },
                    &e.to_string(),
                )),
            };
        }
        match proto::decode_policy_json_states(payload, self.state_dim, self.serve.max_states, &self.limits) {
            Ok(q) => Ok(Query {
                rows: q.rows,
                states: q.values,
                form: if q.many { Form::JsonMany } else { Form::JsonOne },
            }),
            Err(e) => Err(proto::encode_policy_json_error(&e.to_string())),
        }
    }

    /// The reply to a parsed query: its actions, or the error. O(states * TTGO cost).
    pub fn finish(&self, q: Query) -> Vec<u8> {
        let da = self.policy.action_dim();
        let acted = self.act(&q.states);
        match q.form {
            Form::Binary => acted
                .and_then(|a| {
                    let actions = Array2::new(q.rows, da, a).map_err(|e| e.to_string())?;
                    proto::encode(&Message::PolicyReply(PolicyReply { actions })).map_err(|e| e.to_string())
                })
                .unwrap_or_else(|e| error_frame(ErrorCode::Malformed, &e)),
            Form::JsonOne | Form::JsonMany => acted
                .and_then(|a| {
                    if q.form == Form::JsonMany {
                        proto::encode_policy_json_actions(&a, da)
                    } else {
                        proto::encode_policy_json_reply(&a)
                    }
                    .map_err(|e| e.to_string())
                })
                .unwrap_or_else(|e| proto::encode_policy_json_error(&e)),
        }
    }
}

/// How a query came, so its reply goes back the same way.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Form {
    JsonOne,
    JsonMany,
    Binary,
}

/// A parsed query: `rows` states, row-major.
pub struct Query {
    pub states: Vec<f64>,
    pub rows: usize,
    pub form: Form,
}

fn error_frame(code: ErrorCode, msg: &str) -> Vec<u8> {
    proto::encode(&Message::Error(ErrorReply::new(
        proto::Digest::NONE,
        0,
        code,
        msg,
    )))
    .unwrap_or_default()
}

/// Declares the queryable `key` on `session` and answers until the session closes, each
/// query in its own task (see the module doc). `ready` is called once the queryable is
/// declared.
pub async fn serve(
    session: &zenoh::Session,
    key: &str,
    server: Arc<PolicyServer>,
    ready: impl FnOnce(),
) -> Result<(), String> {
    let q = session
        .declare_queryable(key)
        .await
        .map_err(|e| format!("declaring {key}: {e}"))?;
    ready();
    let large = Arc::new(Semaphore::new(server.limits().max_large.max(1)));
    loop {
        let query = q
            .recv_async()
            .await
            .map_err(|e| format!("queryable closed: {e}"))?;
        let server = server.clone();
        let large = large.clone();
        tokio::spawn(async move {
            let (len, binary) = match query.payload() {
                Some(p) => {
                    let first = p
                        .slices()
                        .flat_map(|s| s.iter().copied())
                        .find(|b| !b.is_ascii_whitespace());
                    (p.len(), first == Some(proto::MAGIC[0]))
                }
                None => (0, false),
            };
            let busy = || {
                let msg = "server busy with other large queries, try again";
                if binary {
                    error_frame(ErrorCode::Overloaded, msg)
                } else {
                    proto::encode_policy_json_error(msg)
                }
            };
            let reply = if let Some(r) = server.refuse_unread(len, binary) {
                r
            } else if len <= SMALL_QUERY_BYTES {
                // Parsing a few KiB is cheap; acting inline only on one TTGO chunk.
                let payload = query
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                match server.parse(&payload) {
                    Err(r) => r,
                    Ok(q) if q.rows <= INLINE_STATES => server.finish(q),
                    Ok(q) => match large.try_acquire_owned() {
                        Ok(permit) => {
                            let s = server.clone();
                            let r = tokio::task::spawn_blocking(move || s.finish(q)).await;
                            drop(permit);
                            r.unwrap_or_else(|e| proto::encode_policy_json_error(&format!("internal: {e}")))
                        }
                        Err(_) => busy(),
                    },
                }
            } else if let Ok(permit) = large.try_acquire_owned() {
                let payload = query
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                let r = tokio::task::spawn_blocking(move || server.answer(&payload)).await;
                drop(permit);
                r.unwrap_or_else(|e| proto::encode_policy_json_error(&format!("internal: {e}")))
            } else {
                busy()
            };
            if let Err(e) = query.reply(query.key_expr().clone(), reply).await {
                tracing::warn!("policy reply failed: {e}");
            }
        });
    }
}

/// Sends one query payload to `key` and returns the first reply's bytes, within `timeout`.
pub async fn query(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
) -> Result<Vec<u8>, String> {
    let replies = session
        .get(key)
        .payload(payload)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .await
        .map_err(|e| format!("query {key}: {e}"))?;
    let r = replies
        .recv_async()
        .await
        .map_err(|_| format!("no reply on {key} within {timeout:?}"))?;
    let s = r
        .into_result()
        .map_err(|e| format!("error reply: {:?}", e.payload().to_bytes()))?;
    Ok(s.payload().to_bytes().into_owned())
}
