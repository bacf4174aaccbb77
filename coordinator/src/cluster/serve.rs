//! Serving a trained policy on `ttpi/policy/<name>` (zenoh queryable).
//!
//! Requests, told apart by their first byte:
//! - JSON `{"state": [..]}` -> `{"action": [..]}`;
//! - JSON `{"states": [[..], ..]}` -> `{"actions": [[..], ..]}` (many states, one query);
//! - a binary `PolicyQuery` frame (states `n x state_dim`) -> a `PolicyReply` frame.
//!
//! A bad request gets `{"error": ".."}` (JSON) or an `Error` frame (binary) and the server
//! goes on. States must have the system's dimension and be finite.

use std::sync::Arc;
use std::time::Duration;

use proto::{Array2, ErrorCode, ErrorReply, Limits, Message, PolicyReply, PolicyRequest};
use serde::Deserialize;
use worker::policy::GreedyPolicy;
use worker::System;

/// At most this many states per query.
pub const MAX_STATES: usize = 1 << 16;

/// A policy ready to answer queries.
pub struct PolicyServer {
    pub policy: GreedyPolicy,
    /// The system the policy acts on (its box guard steps it).
    pub sys: Box<dyn System>,
    pub state_dim: usize,
    limits: Limits,
}

#[derive(Deserialize)]
struct ManyJ {
    states: Vec<Vec<f64>>,
}

impl PolicyServer {
    /// Wraps `policy`, a policy of `sys`.
    pub fn new(policy: GreedyPolicy, sys: Box<dyn System>) -> Self {
        PolicyServer {
            policy,
            state_dim: sys.state_dim(),
            sys,
            limits: Limits::default(),
        }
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
        if n > MAX_STATES {
            return Err(format!("{n} states in one query, at most {MAX_STATES}"));
        }
        if states.iter().any(|x| !x.is_finite()) {
            return Err("a state has a non-finite value".into());
        }
        let mut a = vec![0.0; n * self.policy.action_dim()];
        self.policy
            .act(self.sys.as_ref(), states, &mut a)
            .map_err(|e| format!("policy: {e}"))?;
        Ok(a)
    }

    /// Answers one request payload. Never panics. O(states * TTGO cost).
    pub fn answer(&self, payload: &[u8]) -> Vec<u8> {
        let first = payload.iter().copied().find(|b| !b.is_ascii_whitespace());
        if first == Some(proto::MAGIC[0]) {
            return match proto::decode_policy_request(payload, &self.limits) {
                Ok(PolicyRequest::Binary(states)) => {
                    let da = self.policy.action_dim();
                    match self.act(states.data()).and_then(|a| {
                        let actions = Array2::new(states.rows(), da, a).map_err(|e| e.to_string())?;
                        proto::encode(&Message::PolicyReply(PolicyReply { actions }))
                            .map_err(|e| e.to_string())
                    }) {
                        Ok(b) => b,
                        Err(e) => error_frame(ErrorCode::Malformed, &e),
                    }
                }
                Ok(PolicyRequest::Json(_)) => error_frame(ErrorCode::Malformed, "unexpected JSON"),
                Err(e) => error_frame(
                    if matches!(e, proto::ProtoError::Version { .. }) {
                        ErrorCode::Version
                    } else {
                        ErrorCode::Malformed
                    },
                    &e.to_string(),
                ),
            };
        }
        if payload.len() > self.limits.max_payload {
            return proto::encode_policy_json_error("query too large");
        }
        let v: serde_json::Value = match serde_json::from_slice(payload) {
            Ok(v) => v,
            Err(e) => return proto::encode_policy_json_error(&format!("not JSON: {e}")),
        };
        if v.get("states").is_some() {
            let many: ManyJ = match serde_json::from_value(v) {
                Ok(m) => m,
                Err(e) => return proto::encode_policy_json_error(&format!("states: {e}")),
            };
            if let Some(s) = many.states.iter().find(|s| s.len() != self.state_dim) {
                return proto::encode_policy_json_error(&format!(
                    "a state has {} values, {} expected",
                    s.len(),
                    self.state_dim
                ));
            }
            let flat: Vec<f64> = many.states.concat();
            return match self.act(&flat) {
                Ok(a) => {
                    let da = self.policy.action_dim();
                    let rows: Vec<&[f64]> = a.chunks(da.max(1)).collect();
                    serde_json::to_vec(&serde_json::json!({ "actions": rows })).unwrap_or_default()
                }
                Err(e) => proto::encode_policy_json_error(&e),
            };
        }
        match proto::decode_policy_json_query(payload, &self.limits) {
            Ok(s) if s.len() != self.state_dim => proto::encode_policy_json_error(&format!(
                "the state has {} values, {} expected",
                s.len(),
                self.state_dim
            )),
            Ok(s) => match self
                .act(&s)
                .and_then(|a| proto::encode_policy_json_reply(&a).map_err(|e| e.to_string()))
            {
                Ok(b) => b,
                Err(e) => proto::encode_policy_json_error(&e),
            },
            Err(e) => proto::encode_policy_json_error(&e.to_string()),
        }
    }
}

fn error_frame(code: ErrorCode, msg: &str) -> Vec<u8> {
    proto::encode(&Message::Error(ErrorReply::new(0, 0, code, msg))).unwrap_or_default()
}

/// Declares the queryable `key` on `session` and answers until the session closes.
/// `ready` is called once the queryable is declared.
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
    loop {
        let query = q
            .recv_async()
            .await
            .map_err(|e| format!("queryable closed: {e}"))?;
        let server = server.clone();
        let payload = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        // One state is answered inline (tens of microseconds); larger queries go to
        // the blocking pool so that the runtime keeps serving.
        let reply = if payload.len() <= 4096 {
            server.answer(&payload)
        } else {
            match tokio::task::spawn_blocking(move || server.answer(&payload)).await {
                Ok(r) => r,
                Err(e) => proto::encode_policy_json_error(&format!("internal: {e}")),
            }
        };
        if let Err(e) = query.reply(query.key_expr().clone(), reply).await {
            tracing::warn!("policy reply failed: {e}");
        }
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
