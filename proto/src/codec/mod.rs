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
/// Whether `frame` is a `JobPut` or `ModelPut` frame, by its prefix alone (magic and kind
/// byte; nothing else is checked: [`decode`] still validates it). For a receiver that
/// orders puts before later requests (crate docs, "Puts come first"). O(1).
pub fn is_put(frame: &[u8]) -> bool {
    frame.len() >= 8 && frame[..4] == MAGIC && matches!(frame[6], 2 | 3)
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Cancel, Digest, JobSpec, ModelPut};

    #[test]
    fn is_put_reads_the_kind_of_puts_only() {
        let job = encode(&Message::JobPut(JobSpec::new(
            "hard-move",
            Default::default(),
            vec![],
        )))
        .unwrap();
        let model = encode(&Message::ModelPut(ModelPut::new(vec![1, 2, 3]))).unwrap();
        let cancel = encode(&Message::Cancel(Cancel {
            job_id: Digest::NONE,
            batch_id: None,
        }))
        .unwrap();
        assert!(is_put(&job) && is_put(&model));
        assert!(!is_put(&cancel));
        assert!(!is_put(&job[..7]), "too short");
        let mut foreign = job.clone();
        foreign[0] = b'X';
        assert!(!is_put(&foreign), "not a ttpi frame");
    }
}
