//! The JSON form of policy queries on `ttpi/policy/<name>`: `{"state": [..]}` in,
//! `{"action": [..]}` or `{"error": ".."}` out; `{"states": [[..], ..]}` in,
//! `{"actions": [[..], ..]}` out. A server tells it from a binary [`crate::PolicyQuery`]
//! frame by the first byte (`{` or whitespace vs `T` of `TTPI`).
//!
//! A server reads queries with [`decode_policy_json_states`]: a typed, streaming parse
//! straight into one flat `f64` buffer (no generic JSON tree), which stops at the first
//! row of the wrong length and at the first state over its cap, so its memory is
//! `8 * dim * max_states` bytes at most, whatever the payload holds.

use std::fmt;

use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};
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
struct ActionsJ<'a> {
    actions: Vec<&'a [f64]>,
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

/// `{"actions":[[..],..]}`: `actions` holds `rows x dim` values, row-major. O(len).
pub fn encode_policy_json_actions(actions: &[f64], dim: usize) -> Result<Vec<u8>> {
    if dim == 0 || !actions.len().is_multiple_of(dim) {
        return Err(ProtoError::Inconsistent(format!(
            "{} action values do not make rows of {dim}",
            actions.len()
        )));
    }
    if actions.iter().any(|x| !x.is_finite()) {
        return Err(ProtoError::Inconsistent(
            "an action holds a non-finite value".into(),
        ));
    }
    Ok(to_json(&ActionsJ {
        actions: actions.chunks(dim).collect(),
    }))
}

/// The states of a JSON policy query, flattened row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct JsonStates {
    /// `rows * dim` values.
    pub values: Vec<f64>,
    /// Number of states.
    pub rows: usize,
    /// `{"states": ..}` (answer with [`encode_policy_json_actions`]) rather than
    /// `{"state": ..}` (answer with [`encode_policy_json_reply`]).
    pub many: bool,
}

/// Reads `{"state":[dim numbers]}` or `{"states":[[dim numbers], ..]}` (1 to
/// `max_states` rows; other fields are skipped) in one typed pass. Refuses, naming the
/// problem: a payload over `limits.max_payload` before reading it, a row of another
/// length at that row, a state past `max_states` as soon as it starts, both fields or
/// neither, a number out of the f64 range. Memory: the result only. O(len).
pub fn decode_policy_json_states(
    bytes: &[u8],
    dim: usize,
    max_states: usize,
    limits: &Limits,
) -> Result<JsonStates> {
    check_limit("JSON payload", bytes.len() as u64, limits.max_payload as u64)?;
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let seed = QuerySeed {
        dim,
        max_states: max_states.max(1),
    };
    let out = seed
        .deserialize(&mut de)
        .and_then(|v| de.end().map(|()| v))
        .map_err(|e| ProtoError::Malformed(format!("JSON query: {e}")))?;
    Ok(out)
}

#[derive(Clone, Copy)]
struct QuerySeed {
    dim: usize,
    max_states: usize,
}

impl<'de> DeserializeSeed<'de> for QuerySeed {
    type Value = JsonStates;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<JsonStates, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for QuerySeed {
    type Value = JsonStates;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, r#"an object {{"state": [..]}} or {{"states": [[..], ..]}}"#)
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<JsonStates, A::Error> {
        let mut out: Option<JsonStates> = None;
        while let Some(key) = map.next_key::<String>()? {
            let many = match key.as_str() {
                "state" => false,
                "states" => true,
                _ => {
                    map.next_value::<IgnoredAny>()?;
                    continue;
                }
            };
            if out.is_some() {
                return Err(de::Error::custom(
                    r#"a query has one "state" or one "states" field"#,
                ));
            }
            let mut values = Vec::new();
            let rows = if many {
                map.next_value_seed(Rows {
                    dim: self.dim,
                    max: self.max_states,
                    out: &mut values,
                })?
            } else {
                map.next_value_seed(Row {
                    dim: self.dim,
                    index: None,
                    out: &mut values,
                })?;
                1
            };
            out = Some(JsonStates { values, rows, many });
        }
        out.ok_or_else(|| de::Error::custom(r#"no "state" or "states" field"#))
    }
}

/// One state: exactly `dim` numbers appended to `out`. `index`: its row in a `states`
/// list, for the error message.
struct Row<'a> {
    dim: usize,
    index: Option<usize>,
    out: &'a mut Vec<f64>,
}

impl Row<'_> {
    fn name(&self) -> String {
        match self.index {
            Some(i) => format!("state {i}"),
            None => "the state".into(),
        }
    }
}

impl<'de> DeserializeSeed<'de> for Row<'_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Row<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a list of {} numbers", self.dim)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        let mut count = 0;
        while let Some(x) = seq.next_element::<f64>()? {
            count += 1;
            if count > self.dim {
                return Err(de::Error::custom(format!(
                    "{} has more than {} values",
                    self.name(),
                    self.dim
                )));
            }
            self.out.push(x);
        }
        if count != self.dim {
            return Err(de::Error::custom(format!(
                "{} has {count} values, {} expected",
                self.name(),
                self.dim
            )));
        }
        Ok(())
    }
}

/// A list of 1 to `max` states; returns how many.
struct Rows<'a> {
    dim: usize,
    max: usize,
    out: &'a mut Vec<f64>,
}

impl<'de> DeserializeSeed<'de> for Rows<'_> {
    type Value = usize;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<usize, D::Error> {
        d.deserialize_seq(self)
    }
}

/// Refuses an element: the seed asked for a state past the cap.
struct Over(usize);

impl<'de> DeserializeSeed<'de> for Over {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, _: D) -> std::result::Result<(), D::Error> {
        Err(de::Error::custom(format!(
            "more than {} states in one query (the server's cap)",
            self.0
        )))
    }
}

impl<'de> Visitor<'de> for Rows<'_> {
    type Value = usize;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a list of states")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<usize, A::Error> {
        let mut rows = 0;
        loop {
            if rows == self.max {
                // The seed is only asked for an element that is there.
                seq.next_element_seed(Over(self.max))?;
                break;
            }
            let row = Row {
                dim: self.dim,
                index: Some(rows),
                out: &mut *self.out,
            };
            if seq.next_element_seed(row)?.is_none() {
                break;
            }
            rows += 1;
        }
        if rows == 0 {
            return Err(de::Error::custom("an empty list of states"));
        }
        Ok(rows)
    }
}
