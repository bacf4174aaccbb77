//! What the pool sends before a request: a job's spec frame and a model's `ModelPut`
//! frame, each with the id the workers know it by.

use proto::{Digest, Message};

/// A job's identity on the wire and its spec frame.
pub struct JobWire {
    pub job_id: Digest,
    pub frame: Vec<u8>,
}

/// A model version ready to send: its hash and its `ModelPut` frame, or the function to
/// make the frame from on first use (a model that a worker made and holds already: the
/// frame is needed only if another worker must be given it).
pub struct ModelWire {
    pub hash: Digest,
    frame: std::sync::OnceLock<Vec<u8>>,
    source: Option<tt::TtFunction>,
}

impl ModelWire {
    /// A model whose `ModelPut` frame is made. O(1).
    pub fn new(hash: Digest, frame: Vec<u8>) -> Self {
        ModelWire {
            hash,
            frame: frame.into(),
            source: None,
        }
    }

    /// A model named `hash` (the digest of `f`'s blob, as a worker computed it) whose frame
    /// is made on first use. O(1).
    pub fn deferred(hash: Digest, f: tt::TtFunction) -> Self {
        ModelWire {
            hash,
            frame: std::sync::OnceLock::new(),
            source: Some(f),
        }
    }

    /// The `ModelPut` frame (made now if it was deferred: O(model)). A model that cannot
    /// be encoded gives an empty frame, which a worker refuses with an error reply.
    pub fn frame(&self) -> Vec<u8> {
        self.frame
            .get_or_init(|| {
                let encoded = self.source.as_ref().map(|f| {
                    proto::encode_model(f)
                        .and_then(|blob| proto::encode(&Message::ModelPut(proto::ModelPut::new(blob))))
                });
                match encoded {
                    Some(Ok(frame)) => frame,
                    Some(Err(e)) => {
                        tracing::error!(model = %self.hash, "cannot encode the model: {e}");
                        Vec::new()
                    }
                    None => Vec::new(),
                }
            })
            .clone()
    }
}
