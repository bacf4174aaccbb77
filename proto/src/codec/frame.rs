//! Frames: one message each, `prefix | bincode header | padding | bulk`.

use std::collections::BTreeMap;

use bincode::{Decode, Encode};

use super::bytes::{bit_widths, packed_len, put_f64s, put_packed, start, Reader};
use super::cross;
use crate::error::{check_limit, ProtoError, Result};
use crate::hash::Digest;
use crate::limits::Limits;
use crate::message::*;

/// Magic of every frame: ASCII `TTPI`.
pub const MAGIC: [u8; 4] = *b"TTPI";
/// Protocol version written in every frame; a frame of another version is refused.
/// Version 2: job ids and model hashes are SHA3-256 digests (32 bytes), checked against
/// the content by the receiver (version 1 used FNV-1a 64). Version 3: a batch's points
/// and actions may travel as bit-packed grid-node indices instead of f64 coordinates, and
/// `Values.busy_nanos` is the worker's CPU time since its previous reply.
pub const PROTOCOL_VERSION: u16 = 3;

// Header layouts, one per kind. Field order is the wire order (documented in lib.rs).

#[derive(Encode, Decode)]
struct HelloH {
    worker_id: String,
    protocol: u16,
    threads: u32,
    in_flight: u32,
    capacity: u32,
}

#[derive(Encode, Decode)]
struct JobH {
    job_id: [u8; 32],
    system: String,
    params: Vec<(String, String)>,
    models: Vec<(u8, [u8; 32])>,
}

#[derive(Encode, Decode)]
struct ModelPutH {
    hash: [u8; 32],
    blob_len: u64,
}

#[derive(Encode, Decode)]
struct BatchH {
    job_id: [u8; 32],
    batch_id: u64,
    kernel: u8,
    models: Vec<(u8, [u8; 32])>,
    n_points: u64,
    dim: u32,
    /// 0 when the batch has no actions.
    action_dim: u32,
    /// Empty: the points are f64 coordinates; else grid-node indices, bit-packed with
    /// these widths, one per column.
    point_bits: Vec<u8>,
    /// The same for the actions (empty when there are none).
    action_bits: Vec<u8>,
}

#[derive(Encode, Decode)]
struct CancelH {
    job_id: [u8; 32],
    batch_id: Option<u64>,
}

#[derive(Encode, Decode)]
struct ValuesH {
    job_id: [u8; 32],
    batch_id: u64,
    busy_nanos: u64,
    rows: u64,
    cols: u32,
}

#[derive(Encode, Decode)]
struct MissingH {
    job_id: [u8; 32],
    job: bool,
    models: Vec<[u8; 32]>,
}

#[derive(Encode, Decode)]
struct ErrorH {
    job_id: [u8; 32],
    batch_id: u64,
    code: u16,
    message: String,
}

#[derive(Encode, Decode)]
struct AckH {
    id: [u8; 32],
}

#[derive(Encode, Decode)]
struct ArrayH {
    rows: u64,
    cols: u32,
}

#[derive(Encode, Decode)]
struct StepQueryH {
    batch: u64,
    rows: u64,
    state_dim: u32,
    action_dim: u32,
}

#[derive(Encode, Decode)]
struct StepReplyH {
    batch: u64,
    rows: u64,
    state_dim: u32,
}

#[derive(Encode, Decode)]
struct EpisodeQueryH {
    steps: u64,
    state_dim: u32,
    action_dim: u32,
}

#[derive(Encode, Decode)]
struct EpisodeReplyH {
    success: bool,
    mu: Option<f64>,
}

mod kind {
    pub const HELLO: u8 = 1;
    pub const JOB_PUT: u8 = 2;
    pub const MODEL_PUT: u8 = 3;
    pub const BATCH: u8 = 4;
    pub const CANCEL: u8 = 5;
    pub const VALUES: u8 = 6;
    pub const MISSING: u8 = 7;
    pub const ERROR: u8 = 8;
    pub const ACK: u8 = 9;
    pub const POLICY_QUERY: u8 = 10;
    pub const POLICY_REPLY: u8 = 11;
    pub const STEP_QUERY: u8 = 12;
    pub const STEP_REPLY: u8 = 13;
    pub const EPISODE_QUERY: u8 = 14;
    pub const EPISODE_REPLY: u8 = 15;
    pub const CROSS_QUERY: u8 = 16;
    pub const CROSS_REPLY: u8 = 17;
}

fn refs_to_wire(models: &[ModelRef]) -> Vec<(u8, [u8; 32])> {
    models.iter().map(|m| (m.role.code(), m.hash.0)).collect()
}

fn refs_from_wire(models: Vec<(u8, [u8; 32])>, limits: &Limits) -> Result<Vec<ModelRef>> {
    check_limit(
        "model reference count",
        models.len() as u64,
        limits.max_items as u64,
    )?;
    models
        .into_iter()
        .map(|(r, h)| {
            Ok(ModelRef {
                role: ModelRole::from_code(r)?,
                hash: Digest(h),
            })
        })
        .collect()
}

fn dim_u32(what: &'static str, cols: usize) -> Result<u32> {
    u32::try_from(cols).map_err(|_| ProtoError::TooLarge {
        what,
        size: cols as u64,
        limit: u32::MAX as u64,
    })
}

fn f(magic_kind: u8, header: &impl Encode, bulk: usize, limits: &Limits) -> Result<Vec<u8>> {
    start(MAGIC, PROTOCOL_VERSION, magic_kind, header, bulk, limits)
}

/// Encodes a message after [`Message::validate`] with `limits` (all but a `ModelPut`'s
/// content hash, which [`ModelPut::new`] computed and every decoder checks). O(size).
pub fn encode_with(msg: &Message, limits: &Limits) -> Result<Vec<u8>> {
    msg.check(limits, false)?;
    let out = match msg {
        Message::Hello(h) => f(
            kind::HELLO,
            &HelloH {
                worker_id: h.worker_id.clone(),
                protocol: h.protocol,
                threads: h.threads,
                in_flight: h.in_flight,
                capacity: h.capacity,
            },
            0,
            limits,
        )?,
        Message::JobPut(j) => f(
            kind::JOB_PUT,
            &JobH {
                job_id: j.job_id.0,
                system: j.system.clone(),
                params: j.params.iter().map(|(k, v)| (k.clone(), v.clone())).collect(),
                models: refs_to_wire(&j.models),
            },
            0,
            limits,
        )?,
        Message::ModelPut(m) => {
            let h = ModelPutH {
                hash: m.hash.0,
                blob_len: m.blob.len() as u64,
            };
            let mut out = f(kind::MODEL_PUT, &h, m.blob.len(), limits)?;
            out.extend_from_slice(&m.blob);
            out
        }
        Message::Batch(b) => {
            let action_dim = b.actions.as_ref().map_or(0, Columns::cols);
            let widths = |c: &Columns| match c {
                Columns::Coords(_) => vec![],
                Columns::Nodes(a) => bit_widths(a.data(), a.cols()),
            };
            let (point_bits, action_bits) = (widths(&b.points), b.actions.as_ref().map_or(vec![], widths));
            let h = BatchH {
                job_id: b.job_id.0,
                batch_id: b.batch_id,
                kernel: b.kernel.code(),
                models: refs_to_wire(&b.models),
                n_points: b.points.rows() as u64,
                dim: dim_u32("point dimension", b.points.cols())?,
                action_dim: dim_u32("action dimension", action_dim)?,
                point_bits,
                action_bits,
            };
            let bulk = columns_len(&b.points, &h.point_bits)
                + b.actions.as_ref().map_or(0, |a| columns_len(a, &h.action_bits));
            let mut out = f(kind::BATCH, &h, bulk, limits)?;
            put_columns(&mut out, &b.points, &h.point_bits);
            if let Some(a) = &b.actions {
                put_columns(&mut out, a, &h.action_bits);
            }
            out
        }
        Message::Cancel(c) => f(
            kind::CANCEL,
            &CancelH {
                job_id: c.job_id.0,
                batch_id: c.batch_id,
            },
            0,
            limits,
        )?,
        Message::Values(v) => {
            let h = ValuesH {
                job_id: v.job_id.0,
                batch_id: v.batch_id,
                busy_nanos: v.busy_nanos,
                rows: v.values.rows() as u64,
                cols: dim_u32("value dimension", v.values.cols())?,
            };
            array_frame(kind::VALUES, &h, &v.values, limits)?
        }
        Message::Missing(m) => f(
            kind::MISSING,
            &MissingH {
                job_id: m.job_id.0,
                job: m.job,
                models: m.models.iter().map(|h| h.0).collect(),
            },
            0,
            limits,
        )?,
        Message::Error(e) => f(
            kind::ERROR,
            &ErrorH {
                job_id: e.job_id.0,
                batch_id: e.batch_id,
                code: e.code.code(),
                message: e.message.clone(),
            },
            0,
            limits,
        )?,
        Message::Ack(a) => f(kind::ACK, &AckH { id: a.id.0 }, 0, limits)?,
        Message::PolicyQuery(q) => array_message(kind::POLICY_QUERY, &q.states, limits)?,
        Message::PolicyReply(r) => array_message(kind::POLICY_REPLY, &r.actions, limits)?,
        Message::StepQuery(q) => {
            let h = StepQueryH {
                batch: q.batch,
                rows: q.states.rows() as u64,
                state_dim: dim_u32("state dimension", q.states.cols())?,
                action_dim: dim_u32("action dimension", q.actions.cols())?,
            };
            arrays_frame(kind::STEP_QUERY, &h, &[&q.states, &q.actions], limits)?
        }
        Message::StepReply(r) => {
            let h = StepReplyH {
                batch: r.batch,
                rows: r.next.rows() as u64,
                state_dim: dim_u32("state dimension", r.next.cols())?,
            };
            arrays_frame(kind::STEP_REPLY, &h, &[&r.next, &r.reward], limits)?
        }
        Message::EpisodeQuery(q) => {
            let h = EpisodeQueryH {
                steps: q.actions.rows() as u64,
                state_dim: dim_u32("state dimension", q.states.cols())?,
                action_dim: dim_u32("action dimension", q.actions.cols())?,
            };
            arrays_frame(kind::EPISODE_QUERY, &h, &[&q.states, &q.actions], limits)?
        }
        Message::EpisodeReply(r) => f(
            kind::EPISODE_REPLY,
            &EpisodeReplyH {
                success: r.success,
                mu: r.mu,
            },
            0,
            limits,
        )?,
        Message::CrossQuery(q) => {
            let (h, nodes) = cross::encode_query(q, limits)?;
            let mut out = f(kind::CROSS_QUERY, &h, cross::query_bulk_len(&h), limits)?;
            cross::query_bulk(&h, &nodes, &mut out);
            out
        }
        Message::CrossReply(c) => {
            let (h, nodes, model) = cross::encode_reply(c, limits)?;
            let mut out = f(kind::CROSS_REPLY, &h, cross::reply_bulk_len(&h), limits)?;
            cross::reply_bulk(&h, &nodes, &model, &mut out);
            out
        }
    };
    Ok(out)
}

fn columns_len(c: &Columns, widths: &[u8]) -> usize {
    match c {
        Columns::Coords(a) => 8 * a.data().len(),
        // An encodable batch is bounded by the payload limit, far below usize::MAX.
        Columns::Nodes(a) => packed_len(a.rows() as u64, widths).unwrap_or(u64::MAX) as usize,
    }
}

fn put_columns(out: &mut Vec<u8>, c: &Columns, widths: &[u8]) {
    match c {
        Columns::Coords(a) => put_f64s(out, a.data()),
        Columns::Nodes(a) => put_packed(out, a.data(), widths),
    }
}

fn array_frame(kind: u8, header: &impl Encode, a: &Array2, limits: &Limits) -> Result<Vec<u8>> {
    let mut out = f(kind, header, 8 * a.data().len(), limits)?;
    put_f64s(&mut out, a.data());
    Ok(out)
}

fn arrays_frame(kind: u8, header: &impl Encode, arrays: &[&Array2], limits: &Limits) -> Result<Vec<u8>> {
    let bulk = arrays.iter().map(|a| 8 * a.data().len()).sum();
    let mut out = f(kind, header, bulk, limits)?;
    for a in arrays {
        put_f64s(&mut out, a.data());
    }
    Ok(out)
}

fn array_message(kind: u8, a: &Array2, limits: &Limits) -> Result<Vec<u8>> {
    let h = ArrayH {
        rows: a.rows() as u64,
        cols: dim_u32("array dimension", a.cols())?,
    };
    array_frame(kind, &h, a, limits)
}

/// Decodes one frame, checking it against `limits`; never panics and never allocates
/// more than a length already checked against the bytes present (inside a header of
/// `H` bytes, about `16 H`). O(size).
pub fn decode_with(bytes: &[u8], limits: &Limits) -> Result<Message> {
    check_limit("payload", bytes.len() as u64, limits.max_payload as u64)?;
    let mut r = Reader::new(bytes);
    let prefix = r.prefix(MAGIC, PROTOCOL_VERSION)?;
    let msg = match prefix.kind {
        kind::HELLO => {
            let h: HelloH = r.header(limits)?;
            Message::Hello(WorkerHello {
                worker_id: h.worker_id,
                protocol: h.protocol,
                threads: h.threads,
                in_flight: h.in_flight,
                capacity: h.capacity,
            })
        }
        kind::JOB_PUT => {
            let h: JobH = r.header(limits)?;
            check_limit("parameter count", h.params.len() as u64, limits.max_items as u64)?;
            if let Some(w) = h.params.windows(2).find(|w| w[0].0 >= w[1].0) {
                return Err(ProtoError::Inconsistent(format!(
                    "parameter keys not strictly ascending at {:?}",
                    w[1].0
                )));
            }
            Message::JobPut(JobSpec {
                job_id: Digest(h.job_id),
                system: h.system,
                params: h.params.into_iter().collect::<BTreeMap<_, _>>(),
                models: refs_from_wire(h.models, limits)?,
            })
        }
        kind::MODEL_PUT => {
            let h: ModelPutH = r.header(limits)?;
            check_limit("model blob", h.blob_len, limits.max_payload as u64)?;
            let blob = r.take(h.blob_len as usize, "model blob")?.to_vec();
            Message::ModelPut(ModelPut {
                hash: Digest(h.hash),
                blob,
            })
        }
        kind::BATCH => {
            let h: BatchH = r.header(limits)?;
            let kernel = KernelKind::from_code(h.kernel)?;
            let models = refs_from_wire(h.models, limits)?;
            let mut columns = |what, cols: u32, bits: &[u8]| -> Result<Columns> {
                if bits.is_empty() {
                    return Ok(Columns::Coords(r.f64_array(
                        what,
                        h.n_points,
                        cols.into(),
                        limits,
                    )?));
                }
                if bits.len() != cols as usize {
                    return Err(ProtoError::Inconsistent(format!(
                        "{what}: {} bit widths for {cols} columns",
                        bits.len()
                    )));
                }
                Ok(Columns::Nodes(r.packed_array(what, h.n_points, bits, limits)?))
            };
            let points = columns("points", h.dim, &h.point_bits)?;
            let actions = match h.action_dim {
                0 if h.action_bits.is_empty() => None,
                0 => {
                    return Err(ProtoError::Malformed(
                        "bit widths for actions of dimension 0".into(),
                    ))
                }
                d => Some(columns("actions", d, &h.action_bits)?),
            };
            Message::Batch(Batch {
                job_id: Digest(h.job_id),
                batch_id: h.batch_id,
                kernel,
                models,
                points,
                actions,
            })
        }
        kind::CANCEL => {
            let h: CancelH = r.header(limits)?;
            Message::Cancel(Cancel {
                job_id: Digest(h.job_id),
                batch_id: h.batch_id,
            })
        }
        kind::VALUES => {
            let h: ValuesH = r.header(limits)?;
            let values = r.f64_array("values", h.rows, h.cols.into(), limits)?;
            Message::Values(Values {
                job_id: Digest(h.job_id),
                batch_id: h.batch_id,
                busy_nanos: h.busy_nanos,
                values,
            })
        }
        kind::MISSING => {
            let h: MissingH = r.header(limits)?;
            Message::Missing(Missing {
                job_id: Digest(h.job_id),
                job: h.job,
                models: h.models.into_iter().map(Digest).collect(),
            })
        }
        kind::ERROR => {
            let h: ErrorH = r.header(limits)?;
            Message::Error(ErrorReply {
                job_id: Digest(h.job_id),
                batch_id: h.batch_id,
                code: ErrorCode::from_code(h.code),
                message: h.message,
            })
        }
        kind::ACK => {
            let h: AckH = r.header(limits)?;
            Message::Ack(Ack { id: Digest(h.id) })
        }
        kind::POLICY_QUERY => {
            let h: ArrayH = r.header(limits)?;
            let states = r.f64_array("states", h.rows, h.cols.into(), limits)?;
            Message::PolicyQuery(PolicyQuery { states })
        }
        kind::POLICY_REPLY => {
            let h: ArrayH = r.header(limits)?;
            let actions = r.f64_array("actions", h.rows, h.cols.into(), limits)?;
            Message::PolicyReply(PolicyReply { actions })
        }
        kind::STEP_QUERY => {
            let h: StepQueryH = r.header(limits)?;
            let states = r.f64_array("states", h.rows, h.state_dim.into(), limits)?;
            let actions = r.f64_array("actions", h.rows, h.action_dim.into(), limits)?;
            Message::StepQuery(StepQuery {
                batch: h.batch,
                states,
                actions,
            })
        }
        kind::STEP_REPLY => {
            let h: StepReplyH = r.header(limits)?;
            let next = r.f64_array("next", h.rows, h.state_dim.into(), limits)?;
            let reward = r.f64_array("reward", h.rows, 1, limits)?;
            Message::StepReply(StepReply {
                batch: h.batch,
                next,
                reward,
            })
        }
        kind::EPISODE_QUERY => {
            let h: EpisodeQueryH = r.header(limits)?;
            let rows = h
                .steps
                .checked_add(1)
                .ok_or_else(|| ProtoError::Malformed("steps overflow".into()))?;
            let states = r.f64_array("states", rows, h.state_dim.into(), limits)?;
            let actions = r.f64_array("actions", h.steps, h.action_dim.into(), limits)?;
            Message::EpisodeQuery(EpisodeQuery { states, actions })
        }
        kind::EPISODE_REPLY => {
            let h: EpisodeReplyH = r.header(limits)?;
            Message::EpisodeReply(EpisodeReply {
                success: h.success,
                mu: h.mu,
            })
        }
        kind::CROSS_QUERY => Message::CrossQuery(cross::decode_query(&mut r, limits)?),
        kind::CROSS_REPLY => Message::CrossReply(cross::decode_reply(&mut r, limits)?),
        k => return Err(ProtoError::Malformed(format!("unknown message kind {k}"))),
    };
    r.finish()?;
    msg.validate(limits)?;
    Ok(msg)
}

/// [`encode_with`] under [`Limits::default`].
pub fn encode(msg: &Message) -> Result<Vec<u8>> {
    encode_with(msg, &Limits::default())
}

/// [`decode_with`] under [`Limits::default`].
pub fn decode(bytes: &[u8]) -> Result<Message> {
    decode_with(bytes, &Limits::default())
}
