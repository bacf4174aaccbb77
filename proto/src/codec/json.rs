//! The JSON form of policy queries on `ttpi/policy/<name>`: `{"state": [..]}` in,
//! `{"action": [..]}` or `{"error": ".."}` out. A server tells it from a binary
//! [`crate::PolicyQuery`] frame by the first byte (`{` or whitespace vs `T` of `TTPI`).

use serde::{Deserialize, Serialize};

use super::frame::decode_with;
use crate::error::{check_limit, ProtoError, Result};
use crate::limits::Limits;
use crate::message::{Array2, Message};

#[derive(Serialize, Deserialize)]
struct StateJ {
    state: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
struct ActionJ {
    action: Vec<f64>,
}

#[derive(Serialize)]
struct ErrorJ<'a> {
    error: &'a str,
}

/// A decoded policy query in either form.
#[derive(Clone, Debug, PartialEq)]
pub enum PolicyRequest {
    /// One state, from JSON; answer with [`encode_policy_json_reply`].
    Json(Vec<f64>),
    /// Many states, from a binary frame; answer with a [`crate::PolicyReply`] frame.
    Binary(Array2),
}

fn check_vector(what: &'static str, v: &[f64], limits: &Limits) -> Result<()> {
    if v.is_empty() {
        return Err(ProtoError::Inconsistent(format!("empty {what}")));
    }
    check_limit(what, v.len() as u64, limits.max_dim as u64)?;
    if !limits.allow_non_finite && v.iter().any(|x| !x.is_finite()) {
        return Err(ProtoError::Inconsistent(format!(
            "{what} holds a non-finite value"
        )));
    }
    Ok(())
}

fn parse<T: for<'de> Deserialize<'de>>(bytes: &[u8], limits: &Limits) -> Result<T> {
    // serde_json grows vectors as it reads, so bounding the input bounds the memory.
    check_limit("JSON payload", bytes.len() as u64, limits.max_payload as u64)?;
    serde_json::from_slice(bytes).map_err(|e| ProtoError::Malformed(format!("JSON: {e}")))
}

fn to_json(v: &impl Serialize) -> Vec<u8> {
    // Serializing plain structs of f64 vectors and strings to memory cannot fail.
    serde_json::to_vec(v).unwrap_or_default()
}

/// `{"state":[..]}` for one state. O(dim).
pub fn encode_policy_json_query(state: &[f64]) -> Result<Vec<u8>> {
    check_vector("state", state, &Limits::default())?;
    Ok(to_json(&StateJ {
        state: state.to_vec(),
    }))
}

/// The state of a JSON query (other fields are ignored). O(len).
pub fn decode_policy_json_query(bytes: &[u8], limits: &Limits) -> Result<Vec<f64>> {
    let s: StateJ = parse(bytes, limits)?;
    check_vector("state", &s.state, limits)?;
    Ok(s.state)
}

/// `{"action":[..]}`. O(dim).
pub fn encode_policy_json_reply(action: &[f64]) -> Result<Vec<u8>> {
    check_vector("action", action, &Limits::default())?;
    Ok(to_json(&ActionJ {
        action: action.to_vec(),
    }))
}

/// The action of a JSON reply, or the server's `{"error": ..}` as `Malformed`. O(len).
pub fn decode_policy_json_reply(bytes: &[u8], limits: &Limits) -> Result<Vec<f64>> {
    let v: serde_json::Value = parse(bytes, limits)?;
    if let Some(e) = v.get("error").and_then(|e| e.as_str()) {
        return Err(ProtoError::Malformed(format!("policy server error: {e}")));
    }
    let a: ActionJ = serde_json::from_value(v).map_err(|e| ProtoError::Malformed(format!("JSON: {e}")))?;
    check_vector("action", &a.action, limits)?;
    Ok(a.action)
}

/// `{"error":".."}` for a failed JSON query. O(len).
pub fn encode_policy_json_error(message: &str) -> Vec<u8> {
    to_json(&ErrorJ { error: message })
}

/// Decodes a policy query in either form: a `TTPI` frame that must hold a
/// [`crate::PolicyQuery`], or a JSON object. O(len).
pub fn decode_policy_request(bytes: &[u8], limits: &Limits) -> Result<PolicyRequest> {
    if bytes.starts_with(&super::frame::MAGIC[..1]) {
        return match decode_with(bytes, limits)? {
            Message::PolicyQuery(q) => Ok(PolicyRequest::Binary(q.states)),
            other => Err(ProtoError::Malformed(format!(
                "policy key got a {} frame, expected a policy query",
                super::kind_name(&other)
            ))),
        };
    }
    decode_policy_json_query(bytes, limits).map(PolicyRequest::Json)
}
