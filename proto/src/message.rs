//! The messages of the protocol as plain Rust values, and their semantic validation.
//!
//! Nothing here touches bytes: [`crate::codec`] encodes and decodes these types. Every
//! message is checked against [`Limits`] both before it is encoded and after it is
//! decoded, so a peer never receives what this crate would refuse.

use std::collections::BTreeMap;

use crate::cross_job::{check_pivots, CrossQuery, CrossReply};
use crate::error::{check_limit, ProtoError, Result};
pub use crate::external::{EpisodeQuery, EpisodeReply, StepQuery, StepReply};
use crate::hash::{Digest, JobId, ModelHash};
use crate::keys::validate_id;
use crate::limits::Limits;

/// A row-major `rows x cols` array of f64 (points, actions, values). `cols >= 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct Array2 {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Array2 {
    /// An array from its row-major buffer; errors unless `cols >= 1` and
    /// `data.len() == rows * cols`. O(1).
    pub fn new(rows: usize, cols: usize, data: Vec<f64>) -> Result<Self> {
        if cols == 0 {
            return Err(ProtoError::Inconsistent(
                "an array needs at least one column".into(),
            ));
        }
        if rows.checked_mul(cols) != Some(data.len()) {
            return Err(ProtoError::Inconsistent(format!(
                "array ({rows}, {cols}) given {} values",
                data.len()
            )));
        }
        Ok(Array2 { rows, cols, data })
    }
    /// Number of rows (points).
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of columns (dimension).
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// The row-major values.
    pub fn data(&self) -> &[f64] {
        &self.data
    }
    /// Row `i` (panics if `i >= rows`, like slice indexing).
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
    /// The buffer, without copying.
    pub fn into_data(self) -> Vec<f64> {
        self.data
    }

    /// Shape and finiteness against `limits`. O(rows * cols) when non-finite values are refused.
    pub(crate) fn check(&self, what: &'static str, limits: &Limits) -> Result<()> {
        check_limit(what, self.rows as u64, limits.max_points as u64)?;
        check_limit(what, self.cols as u64, limits.max_dim as u64)?;
        if !limits.allow_non_finite {
            if let Some(k) = self.data.iter().position(|v| !v.is_finite()) {
                return Err(ProtoError::Inconsistent(format!(
                    "{what} holds the non-finite value {} at row {}, column {}",
                    self.data[k],
                    k / self.cols,
                    k % self.cols
                )));
            }
        }
        Ok(())
    }
}

/// A row-major `rows x cols` array of grid-node indices (`u16`): entry `(p, j)` stands
/// for node `data[p * cols + j]` of the grid of variable `j`, the grids being those of the
/// job's system (a batch's points: its state grids; its actions: its action grids). On
/// the wire each column takes the bits its largest index needs (a switch: one bit, a
/// 100-node grid: seven) instead of a 64-bit coordinate, for the points a cross asks
/// for, which all lie on grid nodes.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeArray {
    rows: usize,
    cols: usize,
    data: Vec<u16>,
}

impl NodeArray {
    /// An array from its row-major buffer; errors unless `cols >= 1` and
    /// `data.len() == rows * cols`. O(1).
    pub fn new(rows: usize, cols: usize, data: Vec<u16>) -> Result<Self> {
        if cols == 0 || rows.checked_mul(cols) != Some(data.len()) {
            return Err(ProtoError::Inconsistent(format!(
                "node array ({rows}, {cols}) given {} indices",
                data.len()
            )));
        }
        Ok(NodeArray { rows, cols, data })
    }
    /// Number of rows (points).
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of columns (variables).
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// The row-major indices.
    pub fn data(&self) -> &[u16] {
        &self.data
    }
}

/// The points or actions of a batch: coordinates, or nodes of the job's grids.
#[derive(Clone, Debug, PartialEq)]
pub enum Columns {
    /// Coordinates (any point, on the grid or not).
    Coords(Array2),
    /// Grid-node indices (see [`NodeArray`]).
    Nodes(NodeArray),
}

impl From<Array2> for Columns {
    fn from(a: Array2) -> Self {
        Columns::Coords(a)
    }
}

impl Columns {
    /// Number of rows (points).
    pub fn rows(&self) -> usize {
        match self {
            Columns::Coords(a) => a.rows(),
            Columns::Nodes(a) => a.rows(),
        }
    }
    /// Number of columns (variables).
    pub fn cols(&self) -> usize {
        match self {
            Columns::Coords(a) => a.cols(),
            Columns::Nodes(a) => a.cols(),
        }
    }

    /// Coordinates, row-major: `Coords` as they are, or each index of `Nodes` replaced by
    /// its node on `grids` (one grid per column). Errors, naming the first bad entry, when
    /// the column count differs from `grids.len()` or an index is past its grid's end.
    /// O(rows * cols).
    pub fn coords(&self, what: &str, grids: &[tt::Grid]) -> Result<std::borrow::Cow<'_, [f64]>> {
        if self.cols() != grids.len() {
            return Err(ProtoError::Inconsistent(format!(
                "{what} have {} columns, the system has {} variables there",
                self.cols(),
                grids.len()
            )));
        }
        match self {
            Columns::Coords(a) => Ok(a.data().into()),
            Columns::Nodes(a) => {
                let mut out = Vec::with_capacity(a.data.len());
                for (k, &i) in a.data.iter().enumerate() {
                    let g = &grids[k % a.cols];
                    if usize::from(i) >= g.len() {
                        return Err(ProtoError::Inconsistent(format!(
                            "{what} row {}, column {}: node {i} of a grid of {} nodes",
                            k / a.cols,
                            k % a.cols,
                            g.len()
                        )));
                    }
                    out.push(g.node(usize::from(i)));
                }
                Ok(out.into())
            }
        }
    }

    /// Shape (and finiteness of coordinates) against `limits`.
    pub(crate) fn check(&self, what: &'static str, limits: &Limits) -> Result<()> {
        match self {
            Columns::Coords(a) => a.check(what, limits),
            Columns::Nodes(a) => {
                check_limit(what, a.rows as u64, limits.max_points as u64)?;
                check_limit(what, a.cols as u64, limits.max_dim as u64)
            }
        }
    }
}

/// What a model is to a kernel. Wire code in brackets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ModelRole {
    /// The value function V (1).
    Value,
    /// The normalised advantage, used as the policy (2).
    Advantage,
}

impl ModelRole {
    /// The byte that stands for this role on the wire.
    pub fn code(self) -> u8 {
        match self {
            ModelRole::Value => 1,
            ModelRole::Advantage => 2,
        }
    }
    /// The role of a wire byte.
    pub fn from_code(c: u8) -> Result<Self> {
        match c {
            1 => Ok(ModelRole::Value),
            2 => Ok(ModelRole::Advantage),
            _ => Err(ProtoError::Malformed(format!("unknown model role {c}"))),
        }
    }
}

/// A model a kernel needs: its role and the content hash of its blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ModelRef {
    pub role: ModelRole,
    pub hash: ModelHash,
}

/// The kernel a batch asks for. Wire code in brackets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum KernelKind {
    /// Bellman backup `r(s, a) + gamma V(f(s, a))` at (state, action) pairs (1).
    Backup,
    /// Advantage `Q(s, a) - V(s)` at (state, action) pairs (2).
    Advantage,
    /// Next state `f(s, a)` at (state, action) pairs; values have the state's dimension (3).
    Dynamics,
    /// Greedy action of the advantage model at each state; no actions sent (4).
    Policy,
    /// Max backup `max_a r(s, a) + gamma V(f(s, a))` over the job's action table
    /// (`ttpi.backup_actions`) at each state; no actions sent (5).
    BackupMax,
    /// Advantage under given noise `r(s, a) + gamma (V(f(s, a, w)) - V(s))` (stochastic
    /// TTPI); each point's "action" row is its action then its noise, `action_dim +
    /// noise_dim` values (6).
    AdvantageNoisy,
    /// Each point's action polished by the job's `ttpi.polish_passes` passes of
    /// coordinate search on `r(s, a) + gamma V(f(s, a))` over the action grids, starting
    /// from the action sent; values have the action's dimension (7).
    Polish,
}

impl KernelKind {
    /// The byte that stands for this kernel on the wire.
    pub fn code(self) -> u8 {
        match self {
            KernelKind::Backup => 1,
            KernelKind::Advantage => 2,
            KernelKind::Dynamics => 3,
            KernelKind::Policy => 4,
            KernelKind::BackupMax => 5,
            KernelKind::AdvantageNoisy => 6,
            KernelKind::Polish => 7,
        }
    }
    /// The kernel of a wire byte.
    pub fn from_code(c: u8) -> Result<Self> {
        match c {
            1 => Ok(KernelKind::Backup),
            2 => Ok(KernelKind::Advantage),
            3 => Ok(KernelKind::Dynamics),
            4 => Ok(KernelKind::Policy),
            5 => Ok(KernelKind::BackupMax),
            6 => Ok(KernelKind::AdvantageNoisy),
            7 => Ok(KernelKind::Polish),
            _ => Err(ProtoError::Malformed(format!("unknown kernel kind {c}"))),
        }
    }
}

/// Error classes of an [`ErrorReply`]; unknown codes survive as `Other` so that an older
/// peer still reports a newer peer's errors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// The request could not be decoded (1).
    Malformed,
    /// Protocol version mismatch (2).
    Version,
    /// The worker does not know the system (3).
    UnknownSystem,
    /// The system refused its parameters (4).
    BadParams,
    /// A batch names a job the worker was never sent (5).
    UnknownJob,
    /// The kernel failed on this batch (6).
    KernelFailed,
    /// The worker has no room for another batch now (7).
    Overloaded,
    /// The job or batch was cancelled (8).
    Cancelled,
    /// Anything else that went wrong inside the worker (9).
    Internal,
    /// A code this build does not know.
    Other(u16),
}

impl ErrorCode {
    /// The u16 that stands for this code on the wire.
    pub fn code(self) -> u16 {
        match self {
            ErrorCode::Malformed => 1,
            ErrorCode::Version => 2,
            ErrorCode::UnknownSystem => 3,
            ErrorCode::BadParams => 4,
            ErrorCode::UnknownJob => 5,
            ErrorCode::KernelFailed => 6,
            ErrorCode::Overloaded => 7,
            ErrorCode::Cancelled => 8,
            ErrorCode::Internal => 9,
            ErrorCode::Other(c) => c,
        }
    }
    /// The code of a wire u16 (never fails).
    pub fn from_code(c: u16) -> Self {
        match c {
            1 => ErrorCode::Malformed,
            2 => ErrorCode::Version,
            3 => ErrorCode::UnknownSystem,
            4 => ErrorCode::BadParams,
            5 => ErrorCode::UnknownJob,
            6 => ErrorCode::KernelFailed,
            7 => ErrorCode::Overloaded,
            8 => ErrorCode::Cancelled,
            9 => ErrorCode::Internal,
            c => ErrorCode::Other(c),
        }
    }
}

/// A worker introducing itself, and later reporting its load.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WorkerHello {
    pub worker_id: String,
    /// The protocol version the worker speaks ([`crate::PROTOCOL_VERSION`] for this build).
    pub protocol: u16,
    /// Threads it evaluates kernels with.
    pub threads: u32,
    /// Batches it is computing now.
    pub in_flight: u32,
    /// Batches it accepts at once.
    pub capacity: u32,
}

/// A job: which system, with which parameters, and the models current when it was sent
/// (a hint to prefetch; each [`Batch`] names the models it must use).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JobSpec {
    /// [`JobSpec::content_id`] of `system` and `params`; a decoder refuses any other.
    pub job_id: JobId,
    pub system: String,
    /// `key=value` parameters of the system (encoded sorted by key, so canonically).
    pub params: BTreeMap<String, String>,
    pub models: Vec<ModelRef>,
}

impl JobSpec {
    /// A job with its id computed from its content. O(size of the parameters).
    pub fn new(system: &str, params: BTreeMap<String, String>, models: Vec<ModelRef>) -> Self {
        JobSpec {
            job_id: Self::content_id(system, &params),
            system: system.to_string(),
            params,
            models,
        }
    }

    /// The identity of a job: SHA3-256 of the system name, then `\0key=value` for each
    /// parameter in key order (UTF-8). Neither names nor parameters may hold a control
    /// character and keys hold no `=`, so distinct jobs have distinct byte strings. The
    /// models are not part of it: they are a prefetch hint, and each batch names its own.
    /// O(size of the parameters).
    pub fn content_id(system: &str, params: &BTreeMap<String, String>) -> JobId {
        let mut parts: Vec<&[u8]> = vec![system.as_bytes()];
        for (k, v) in params {
            parts.extend([&b"\0"[..], k.as_bytes(), b"=", v.as_bytes()]);
        }
        Digest::of_parts(parts)
    }
}

/// A model blob (see [`crate::codec::encode_model`]) sent once per version.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelPut {
    /// SHA3-256 of `blob`; checked on decoding.
    pub hash: ModelHash,
    pub blob: Vec<u8>,
}

impl ModelPut {
    /// Wraps a blob with its content hash. O(len).
    pub fn new(blob: Vec<u8>) -> Self {
        ModelPut {
            hash: ModelHash::of(&blob),
            blob,
        }
    }
}

/// One batch of kernel evaluations.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub job_id: JobId,
    pub batch_id: u64,
    pub kernel: KernelKind,
    /// At most one model per role.
    pub models: Vec<ModelRef>,
    /// `(n_points, state_dim)`.
    pub points: Columns,
    /// `(n_points, action_dim)`, one action per point, when the kernel takes actions.
    pub actions: Option<Columns>,
}

/// Stop a whole job (`batch_id: None`) or one batch of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cancel {
    pub job_id: JobId,
    pub batch_id: Option<u64>,
}

/// Kernel results: one row per point of the batch.
#[derive(Clone, Debug, PartialEq)]
pub struct Values {
    pub job_id: JobId,
    pub batch_id: u64,
    /// CPU nanoseconds the worker process used since its previous `Values` reply (all its
    /// threads: kernels, decoding, network). Summed over replies, the worker's busy time,
    /// which the coordinator compares with its own CPU time.
    pub busy_nanos: u64,
    pub values: Array2,
}

/// The worker cannot run a batch until it is sent the job and/or these models.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Missing {
    pub job_id: JobId,
    /// True when the job spec itself is unknown to the worker.
    pub job: bool,
    pub models: Vec<ModelHash>,
}

/// A failure: code and a one-line message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ErrorReply {
    pub job_id: JobId,
    pub batch_id: u64,
    pub code: ErrorCode,
    pub message: String,
}

impl ErrorReply {
    /// An error reply whose message is made one line (control characters become spaces)
    /// and cut at a character boundary to `max_string` of the default limits. `job_id` is
    /// [`Digest::NONE`] when the request named no job (or could not be read). O(len).
    pub fn new(job_id: JobId, batch_id: u64, code: ErrorCode, message: &str) -> Self {
        let max = Limits::default().max_string;
        let mut m: String = message
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect();
        if m.len() > max {
            let mut end = max;
            while !m.is_char_boundary(end) {
                end -= 1;
            }
            m.truncate(end);
        }
        ErrorReply {
            job_id,
            batch_id,
            code,
            message: m,
        }
    }
}

/// Acknowledges a job put or cancel (`id` = job id) or a model put (`id` = model hash).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ack {
    pub id: Digest,
}

/// Binary policy query: many states at once, `(n_states, state_dim)`.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyQuery {
    pub states: Array2,
}

/// Binary policy reply: one action per state, `(n_states, action_dim)`.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyReply {
    pub actions: Array2,
}

/// Every message of the protocol. The wire kind byte is in brackets.
#[derive(Clone, Debug, PartialEq)]
pub enum Message {
    Hello(WorkerHello),         // 1
    JobPut(JobSpec),            // 2
    ModelPut(ModelPut),         // 3
    Batch(Batch),               // 4
    Cancel(Cancel),             // 5
    Values(Values),             // 6
    Missing(Missing),           // 7
    Error(ErrorReply),          // 8
    Ack(Ack),                   // 9
    PolicyQuery(PolicyQuery),   // 10
    PolicyReply(PolicyReply),   // 11
    StepQuery(StepQuery),       // 12
    StepReply(StepReply),       // 13
    EpisodeQuery(EpisodeQuery), // 14
    EpisodeReply(EpisodeReply), // 15
    CrossQuery(CrossQuery),     // 16
    CrossReply(CrossReply),     // 17
}

fn check_string(what: &'static str, s: &str, limits: &Limits) -> Result<()> {
    check_limit(what, s.len() as u64, limits.max_string as u64)?;
    if s.chars().any(char::is_control) {
        return Err(ProtoError::Inconsistent(format!(
            "{what} contains a control character"
        )));
    }
    Ok(())
}

fn check_models(models: &[ModelRef], limits: &Limits) -> Result<()> {
    check_limit(
        "model reference count",
        models.len() as u64,
        limits.max_items as u64,
    )?;
    for (k, m) in models.iter().enumerate() {
        if models[..k].iter().any(|o| o.role == m.role) {
            return Err(ProtoError::Inconsistent(format!(
                "two models with role {:?}",
                m.role
            )));
        }
    }
    Ok(())
}

impl Message {
    /// Checks every bound and invariant of the message against `limits`: ids and
    /// strings, list lengths, array shapes and finiteness, one model per role, actions
    /// matching points. O(size of the message).
    pub fn validate(&self, limits: &Limits) -> Result<()> {
        self.check(limits, true)
    }

    /// [`Message::validate`], the model blob's hash checked only when `hashes` (the
    /// encoder skips it: [`ModelPut::new`] computed it from the same bytes, and hashing a
    /// model costs as much as encoding it; every decoder checks it).
    pub(crate) fn check(&self, limits: &Limits, hashes: bool) -> Result<()> {
        match self {
            Message::Hello(h) => validate_id(&h.worker_id),
            Message::JobPut(j) => {
                validate_id(&j.system)?;
                check_limit("parameter count", j.params.len() as u64, limits.max_items as u64)?;
                for (k, v) in &j.params {
                    check_string("parameter key", k, limits)?;
                    check_string("parameter value", v, limits)?;
                    if k.is_empty() || k.contains('=') {
                        return Err(ProtoError::Inconsistent(format!(
                            "parameter key {k:?} is empty or contains '='"
                        )));
                    }
                }
                let id = JobSpec::content_id(&j.system, &j.params);
                if id != j.job_id {
                    return Err(ProtoError::Inconsistent(format!(
                        "job id {} does not match its content (which hashes to {})",
                        j.job_id, id
                    )));
                }
                check_models(&j.models, limits)
            }
            Message::ModelPut(m) => {
                check_limit("model blob", m.blob.len() as u64, limits.max_payload as u64)?;
                if hashes && ModelHash::of(&m.blob) != m.hash {
                    return Err(ProtoError::Inconsistent(format!(
                        "model blob hashes to {}, announced as {}",
                        ModelHash::of(&m.blob),
                        m.hash
                    )));
                }
                Ok(())
            }
            Message::Batch(b) => {
                check_models(&b.models, limits)?;
                b.points.check("points", limits)?;
                if let Some(a) = &b.actions {
                    a.check("actions", limits)?;
                    if a.rows() != b.points.rows() {
                        return Err(ProtoError::Inconsistent(format!(
                            "{} actions for {} points",
                            a.rows(),
                            b.points.rows()
                        )));
                    }
                }
                Ok(())
            }
            Message::Cancel(_) | Message::Ack(_) => Ok(()),
            Message::Values(v) => v.values.check("values", limits),
            Message::Missing(m) => check_limit(
                "missing model count",
                m.models.len() as u64,
                limits.max_items as u64,
            ),
            Message::Error(e) => check_string("error message", &e.message, limits),
            Message::PolicyQuery(q) => q.states.check("states", limits),
            Message::PolicyReply(r) => r.actions.check("actions", limits),
            Message::StepQuery(q) => q.validate(limits),
            Message::StepReply(r) => r.validate(limits),
            Message::EpisodeQuery(q) => q.validate(limits),
            Message::EpisodeReply(r) => r.validate(),
            Message::CrossQuery(q) => {
                check_models(&q.models, limits)?;
                q.spec.validate()?;
                q.warm.as_ref().map_or(Ok(()), |p| check_pivots(p, limits))
            }
            Message::CrossReply(c) => check_pivots(&c.pivots, limits),
        }
    }
}
