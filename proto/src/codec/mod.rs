//! The one module that turns messages into bytes and back.
//!
//! Headers are bincode 2 with fixed-width little-endian integers; bulk arrays are raw
//! little-endian f64 after the header, padded to an 8-byte offset. Layouts are documented
//! byte by byte in the crate docs.

mod bytes;
mod cross;
mod frame;
mod json;
mod model;

pub use frame::{decode, decode_with, encode, encode_with, MAGIC, PROTOCOL_VERSION};
pub use json::{
    decode_policy_json_query, decode_policy_json_reply, decode_policy_json_states, decode_policy_request,
    encode_policy_json_actions, encode_policy_json_error, encode_policy_json_query, encode_policy_json_reply,
    JsonStates, PolicyRequest,
};
pub use model::{
    decode_model, decode_model_with, encode_model, encode_model_with, model_hash, MODEL_MAGIC, MODEL_VERSION,
};

use crate::message::Message;

/// The name of a message's kind, for error messages and logs.
pub fn kind_name(msg: &Message) -> &'static str {
    match msg {
        Message::Hello(_) => "hello",
        Message::JobPut(_) => "job put",
        Message::ModelPut(_) => "model put",
        Message::Batch(_) => "batch",
        Message::Cancel(_) => "cancel",
        Message::Values(_) => "values",
        Message::Missing(_) => "missing",
        Message::Error(_) => "error",
        Message::Ack(_) => "ack",
        Message::PolicyQuery(_) => "policy query",
        Message::PolicyReply(_) => "policy reply",
        Message::StepQuery(_) => "step query",
        Message::StepReply(_) => "step reply",
        Message::EpisodeQuery(_) => "episode query",
        Message::EpisodeReply(_) => "episode reply",
        Message::CrossQuery(_) => "cross query",
        Message::CrossReply(_) => "cross reply",
    }
}
