//! # proto: the ttpi wire protocol
//!
//! Messages between the coordinator, its workers and policy clients; their key
//! expressions; their encoding. Pure data and bytes: no network, no zenoh. Everything
//! that turns messages into bytes lives in [`codec`]; [`message`] holds the plain types,
//! [`keys`] the key expressions, [`hash`] the content identities (SHA3-256) of models and jobs, [`limits`] the bounds
//! a decoder enforces.
//!
//! Decoding never panics and never allocates more than a length it has checked against
//! the bytes actually present (inside a bincode header of `H` bytes, at most about `16 H`
//! bytes, at least 1 KiB: bincode checks each declared container size against a claim
//! limit scaled to the header before reserving it).
//! Every malformed, truncated, oversized or inconsistent input is a [`ProtoError`].
//!
//! ## Key expressions
//!
//! | key | declared by | carries |
//! | --- | --- | --- |
//! | `ttpi/workers/<worker>` | worker: liveliness token, declared after its queryable | nothing; alive means ready |
//! | `ttpi/coordinators/<id>` | coordinator: liveliness token (`<id>`: its zenoh session id) | nothing; workers log its arrival and loss |
//! | `ttpi/work/<worker>` | worker: queryable (one key per worker: zenoh does not load-balance) | request frames; reply frames |
//! | `ttpi/load/<worker>` | worker: put | `Hello` frames as load reports |
//! | `ttpi/models/<hash>` | coordinator: queryable | the model blob whose SHA3-256 is `<hash>` (64 lower-case hex digits) |
//! | `ttpi/cancel` | coordinator: put (congestion control `Block`) | `Cancel` frames, to every worker |
//! | `ttpi/dynamics/<name>/step` | external dynamics process: queryable | `StepQuery` frames -> `StepReply` (or `Error`) frames |
//! | `ttpi/dynamics/<name>/spec` | external dynamics process: queryable | anything -> the system spec it serves, as JSON text (`worker::spec`) |
//! | `ttpi/dynamics/<name>/episode` | external dynamics process, when it judges episodes: queryable | `EpisodeQuery` -> `EpisodeReply` (or `Error`) frames |
//! | `ttpi/policy/<name>` | policy server: queryable | JSON `{"state":[..]}` -> `{"action":[..]}` or `{"error":".."}`; or a `PolicyQuery` frame -> `PolicyReply` frame |
//!
//! `<worker>` and `<name>` are 1 to 128 bytes of UTF-8 without `/ * $ ? #`, whitespace
//! or control characters ([`keys::validate_id`]).
//!
//! A typical exchange on `ttpi/work/<worker>`: `Batch` -> `Missing { job, models }`;
//! the coordinator sends `JobPut` and `ModelPut`s (each answered by `Ack`) and resends the
//! `Batch` -> `Values` (or `Error`). Models are cached by hash, so each is sent once per
//! worker per version. A `CrossQuery` is answered the same way (`Missing` first if need
//! be), with a `CrossReply`.
//!
//! **Puts come first.** `ttpi-worker` stores a `JobPut` or `ModelPut` before it takes the
//! next query from its queryable (other requests are handled concurrently), and zenoh
//! delivers one session's queries on one key in order. So a coordinator may send the puts
//! a request needs and the request right behind them, without waiting for the `Ack`s:
//! one round trip instead of one per put (`ttpi` does this for cross jobs). A request
//! that still finds something missing (a put that failed or was evicted) gets `Missing`.
//! [`codec::is_put`] reads a frame's kind without decoding it.
//!
//! Conventions of `ttpi-worker` on top of the frames: every reply, errors included, is
//! an ordinary zenoh reply whose payload is one frame (an `Error` frame, never a zenoh
//! error reply); a `Hello` query is answered with the worker's own `Hello` (protocol,
//! threads, capacity), which the coordinator asks on discovery so that a version
//! mismatch is refused before any batch; job parameters whose key starts with `ttpi.`
//! are job settings, not system parameters (`ttpi.beam`: TTGO beam width of the Policy
//! kernel, 1..=1024, default 10; `ttpi.ttgo_refine`, `ttpi.box_guard` likewise;
//! `ttpi.action_hold`: every kernel steps the system with each action held that many
//! steps, 1..=1000, default 1; `ttpi.backup_actions`: nodes per action variable of the
//! BackupMax kernel's action table, which a job without it refuses; `ttpi.polish_passes`:
//! coordinate passes of the Polish kernel, 1..=64, which a job without it refuses); a
//! Backup / Advantage / BackupMax / AdvantageNoisy / Polish batch names a role-1 (value)
//! model, a Policy batch a role-2 (advantage) model.
//!
//! ## Identities
//!
//! Ids are 32-byte SHA3-256 digests (`id` below), written as 64 lower-case hex digits in
//! keys and logs ([`Digest`]):
//! - a model's hash is the digest of its blob's bytes;
//! - a job's id is the digest of `system`, then `\0key=value` for each parameter in key
//!   order, UTF-8 ([`JobSpec::content_id`]); its model list is not part of it.
//!
//! A receiver recomputes both: a `JobPut` or `ModelPut` whose id does not match its
//! content is refused (`Error`, code 1), so a peer on a shared network cannot put other
//! content under an id that a coordinator uses. An `Error` about no particular job (a
//! frame that could not be read) carries the all-zero id.
//!
//! ## Frame layout
//!
//! Every message is one frame. All integers little-endian.
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 4 | magic, ASCII `TTPI` (`54 54 50 49`) |
//! | 4 | 2 | protocol version, u16 (= [`PROTOCOL_VERSION`], 3); any other value is refused (`Error` code 2, naming both versions) |
//! | 6 | 1 | kind, u8 (table below) |
//! | 7 | 1 | flags, u8, must be 0 |
//! | 8 | 4 | `H`, header length in bytes, u32 |
//! | 12 | `H` | header, fields of the kind's row below, encoded as listed next |
//! | 12+`H` | `P` | zero bytes, `P = (8 - (12 + H) % 8) % 8`, so bulk starts 8-aligned |
//! | 12+`H`+`P` | rest | bulk: raw arrays of the kind's row, in order; the frame ends exactly there |
//!
//! Header field encoding (bincode 2.0.1, `standard()` with fixed-int little-endian):
//! `u8`/`bool` 1 byte (`bool` is 0 or 1); `u16`/`u32`/`u64` 2/4/8 bytes; `f64` 8 bytes
//! IEEE-754; `id` 32 raw bytes (no length); `str` = u64 byte length + UTF-8 bytes; `list<T>` = u64 count + items;
//! `opt<T>` = u8 0 (absent) or u8 1 + `T`; a tuple `(A, B)` = `A` then `B`. A header must
//! be consumed exactly by its fields.
//!
//! Bulk `f64[r x c]` is `r * c` IEEE-754 doubles, 8 bytes each, row-major. Bulk
//! `bits[r x c]` with widths `w_0..w_{c-1}` (each 1 to 16) is one bit stream: row by row,
//! column 0 of a row first, each index in `w_j` bits, least significant bit first,
//! filling each byte from its least significant bit; then zero bits to the byte's end and
//! zero bytes to a multiple of 8 (so a 2-node variable costs one bit a point). The sender
//! gives each column the fewest bits that hold its largest index. Entry `(p, j)` is the
//! index of a node of variable `j`'s grid, the grids being the job's system's (a batch's
//! points: its state grids, in order; its actions: its action grids), as `tt::Grid::node`
//! computes them; the receiver refuses an index past its grid's end, and more than
//! `max_payload / 8` indices in one array.
//! Model references `ref` are `(u8 role, id hash)`; roles: 1 value function, 2
//! normalised advantage (policy). Kernel codes: 1 Backup, 2 Advantage, 3 Dynamics,
//! 4 Policy, 5 BackupMax (no actions: the max over the job's action table),
//! 6 AdvantageNoisy (each action row is the action, then the noise outcome), 7 Polish
//! (each action row is the starting action; the reply's rows are the polished actions).
//!
//! | kind | message | header fields, in order | bulk |
//! | --- | --- | --- | --- |
//! | 1 | `Hello` (worker hello / load report) | `str worker_id, u16 protocol, u32 threads, u32 in_flight, u32 capacity` | none |
//! | 2 | `JobPut` | `id job_id, str system` (a name, as for keys), `list<(str key, str value)> params` (keys non-empty, no `=`, strictly ascending), `list<ref> models`; `job_id` must be the job's content id | none |
//! | 3 | `ModelPut` | `id hash, u64 blob_len` | `blob_len` bytes of model blob; its SHA3-256 must equal `hash` |
//! | 4 | `Batch` | `id job_id, u64 batch_id, u8 kernel, list<ref> models` (one per role), `u64 n, u32 dim, u32 action_dim, list<u8> point_bits, list<u8> action_bits` | points, then actions unless `action_dim` = 0; each `f64[n x cols]` when its `_bits` list is empty, else `bits[n x cols]`: grid-node indices bit-packed with those widths, one per column |
//! | 5 | `Cancel` | `id job_id, opt<u64> batch_id` (absent: the whole job) | none |
//! | 6 | `Values` | `id job_id, u64 batch_id, u64 busy_nanos` (the worker process's CPU time since its previous `Values`), `u64 rows, u32 cols` | `f64[rows x cols]` |
//! | 7 | `Missing` | `id job_id, bool job` (job spec unknown), `list<id> models` (hashes) | none |
//! | 8 | `Error` | `id job_id, u64 batch_id, u16 code, str message` (one line) | none |
//! | 9 | `Ack` | `id id` (job id or model hash acknowledged) | none |
//! | 10 | `PolicyQuery` | `u64 rows, u32 cols` | states `f64[rows x cols]` |
//! | 11 | `PolicyReply` | `u64 rows, u32 cols` | actions `f64[rows x cols]` |
//! | 12 | `StepQuery` | `u64 batch, u64 rows, u32 state_dim, u32 action_dim` | states `f64[rows x state_dim]`, actions `f64[rows x action_dim]` |
//! | 13 | `StepReply` | `u64 batch` (the query's), `u64 rows, u32 state_dim` | next states `f64[rows x state_dim]`, rewards `f64[rows x 1]` (`R = r dt`) |
//! | 14 | `EpisodeQuery` | `u64 steps, u32 state_dim, u32 action_dim` | states `f64[(steps + 1) x state_dim]` (initial state first), actions `f64[steps x action_dim]` |
//! | 15 | `EpisodeReply` | `bool success, opt<f64> mu` (only for a success) | none |
//! | 16 | `CrossQuery` (a cross job, [`cross_job`]) | `id job_id, u64 batch_id, u8 kernel` (2 Advantage, on the state and action grids; 1 Backup of the job's greedy policy, on the state grids), `list<ref> models` (the role-1 value model; a Backup cross also the role-2 policy), `spec, pivots warm, u8 keep` (an Advantage cross's result kept as a model, interpolated 1 linearly or 2 cubically on every variable; 0 not kept) | warm-start pivots `bits[R x d]` unless `warm` is empty |
//! | 17 | `CrossReply` | `id job_id, u64 batch_id, u64 busy_nanos` (as in `Values`), `u64 evals, u64 calls, u8 termination` (1 converged, 2 evaluation budget, 3 rank cap, 4 sweep budget), `u64 sweeps, f64 pivot_error, opt<f64> holdout_error, opt<f64> search_error, u64 search_evals, u64 policy_queries` (TTGO queries a Backup cross ran), `opt<id> kept` (the hash of the kept model: the blob below), `pivots pivots, u64 model_len` | the pivots `bits[R x d]`, then `model_len` bytes: the TT as a model blob on the cross's grids (with the kept interpolation, else linear) |
//!
//! A cross job's `spec` is the cross's options, in this order: `f64 tol, f64
//! pivot_margin, f64 min_pivot_margin, u64 max_rank, u64 max_evals, u64 max_sweeps, u64
//! holdout, u64 seed, u64 rook_passes, u64 expected_evals, u64 error_search, f64
//! error_search_gate, u64 error_search_cycles, u64 error_search_probes, u8 bond_order` (0
//! sequential, 1 even-odd), `u64 growth_divisor, bool mid_sweep_stop` (the fields of
//! `tt::cross::CrossOptions`; a worker refuses `max_evals` above 2^30, `max_rank` above
//! 4096 and the other counts above 2^24). `pivots` is `list<u64> sizes, list<u32> ranks,
//! list<u8> bits`: the grid sizes of the `d` variables (empty, with empty `ranks` and
//! `bits`: no pivots), each bond's pivot count `r_b` (`d - 1` entries) and the bit width
//! of each variable; the bulk holds `R = sum r_b` rows, bond 0's first, each a pivot's
//! whole multi-index (its `b + 1` row-pivot nodes, then its `d - 1 - b` column-pivot
//! nodes), bit-packed as a batch's node indices. The worker runs the cross with the
//! kernel of a batch of that kind on the job's training model (Advantage: on the state
//! then action grids; Backup: on the state grids, at the actions its Policy kernel gives
//! for the role-2 model), so its TT is the one the coordinator would have built from
//! batches. A kept result is held like a put model, under the hash the reply names. A
//! worker that predates kinds 16 and 17 answers a `CrossQuery` with an `Error` (code 1).
//!
//! An external dynamics process answers a `StepQuery` it cannot compute with an `Error`
//! frame (job id all zero, `batch_id` = the query's batch, code 6, its exception's message
//! on one line); the caller turns it, a wrong shape, a non-finite entry (named by row and
//! column) or a timeout into one error naming the system and the batch.
//!
//! Error codes: 1 malformed request, 2 version, 3 unknown system, 4 bad parameters,
//! 5 unknown job, 6 kernel failed, 7 overloaded, 8 cancelled, 9 internal; others are kept
//! as [`ErrorCode::Other`].
//!
//! Example, `Cancel` of a whole job (48 bytes: 12 prefix, 33 header, 3 padding):
//!
//! ```
//! let job = proto::Digest([7; 32]);
//! let msg = proto::Message::Cancel(proto::Cancel { job_id: job, batch_id: None });
//! let bytes = proto::encode(&msg).unwrap();
//! let mut want = vec![0x54, 0x54, 0x50, 0x49, 3, 0, 5, 0, 33, 0, 0, 0]; // TTPI, v3, kind 5, flags, H = 33
//! want.extend([7; 32]); // id job_id: 32 raw bytes
//! want.push(0); // opt<u64> batch_id: absent
//! want.extend([0; 3]); // padding to 48
//! assert_eq!(bytes, want);
//! ```
//!
//! ## Model blob layout
//!
//! A `tt::TtFunction` travels as an opaque blob ([`encode_model`], [`decode_model`]); the
//! encoding is canonical, so [`Digest::of`] its bytes (SHA3-256, see [`hash`]) names
//! the version.
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 4 | magic, ASCII `TTFN` |
//! | 4 | 2 | blob version, u16 (= [`MODEL_VERSION`], 1) |
//! | 6 | 1 | kind, u8 = 1 |
//! | 7 | 1 | flags, u8 = 0 |
//! | 8 | 4 | `H`, header length, u32 |
//! | 12 | `H` | header: `list<grid> grids, list<u8> interp, list<(u32 r0, u32 n, u32 r1)> shapes` |
//! | 12+`H` | `P` | zero padding to an 8-byte offset, as in frames |
//! | then | rest | core `k = 0..d` in order, each `r0 * n * r1` f64, element `(a, i, b)` at `a + r0 * (i + n * b)` |
//!
//! `d = len(shapes) = len(grids) = len(interp)`, `1 <= d <= max_dim`; ranks chain with
//! `r0` of the first and `r1` of the last core equal to 1. `grid` is a u32 variant then
//! its fields: 0 Uniform `f64 lo, f64 hi, u64 n`; 1 Periodic `f64 lo, f64 hi, u64 n`;
//! 2 Discrete `list<f64> values`. `interp`: 0 linear, 1 cubic.
//!
//! ## Bounds
//!
//! [`Limits::default`]: payload 64 MiB, header 64 KiB, 2^24 rows, 256 columns or model
//! variables, strings 4 KiB, lists 256 entries, no NaN or infinity in arrays or models.
//! Encoders check the same bounds, so what this crate sends it also accepts.

pub mod codec;
pub mod cross_job;
pub mod error;
pub mod external;
pub mod hash;
pub mod keys;
pub mod limits;
pub mod message;

pub use codec::{
    decode, decode_model, decode_model_with, decode_policy_json_query, decode_policy_json_reply,
    decode_policy_json_states, decode_policy_request, decode_with, encode, encode_model, encode_model_with,
    encode_policy_json_actions, encode_policy_json_error, encode_policy_json_query, encode_policy_json_reply,
    encode_with, model_hash, JsonStates, PolicyRequest, MAGIC, MODEL_MAGIC, MODEL_VERSION, PROTOCOL_VERSION,
};
pub use cross_job::{CrossQuery, CrossReply, CrossSpec};
pub use error::{ProtoError, Result};
pub use external::{EpisodeQuery, EpisodeReply, StepQuery, StepReply};
pub use hash::{Digest, JobId, ModelHash};
pub use limits::{Limits, HEADER_HARD_LIMIT};
pub use message::{
    Ack, Array2, Batch, Cancel, Columns, ErrorCode, ErrorReply, JobSpec, KernelKind, Message, Missing,
    ModelPut, ModelRef, ModelRole, NodeArray, PolicyQuery, PolicyReply, Values, WorkerHello,
};
