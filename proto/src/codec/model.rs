//! Model blobs: a `tt::TtFunction` as `prefix | bincode header | padding | core data`.
//!
//! The bytes are canonical (one encoding per function, bit for bit), so their SHA3-256
//! names the model version.

use bincode::{Decode, Encode};
use tt::{Core, Grid, Interp, TensorTrain, TtFunction};

use super::bytes::{put_f64s, start, Reader};
use crate::error::{check_limit, ProtoError, Result};
use crate::hash::ModelHash;
use crate::limits::Limits;

/// Magic of a model blob: ASCII `TTFN`.
pub const MODEL_MAGIC: [u8; 4] = *b"TTFN";
/// Version of the model blob layout.
pub const MODEL_VERSION: u16 = 1;
/// Kind byte of a model blob's prefix.
const MODEL_KIND: u8 = 1;

#[derive(Encode, Decode)]
enum GridW {
    Uniform { lo: f64, hi: f64, n: u64 },
    Periodic { lo: f64, hi: f64, n: u64 },
    Discrete { values: Vec<f64> },
}

#[derive(Encode, Decode)]
struct ModelH {
    grids: Vec<GridW>,
    interp: Vec<u8>,
    /// `(r0, n, r1)` of each core.
    shapes: Vec<(u32, u32, u32)>,
}

fn u32_of(x: usize) -> Result<u32> {
    u32::try_from(x).map_err(|_| ProtoError::TooLarge {
        what: "core dimension",
        size: x as u64,
        limit: u32::MAX as u64,
    })
}

/// Encodes a function as a model blob under `limits` (dimension, finiteness, size).
/// O(number of TT parameters).
pub fn encode_model_with(f: &TtFunction, limits: &Limits) -> Result<Vec<u8>> {
    let cores = f.tt.cores();
    check_limit("model dimension", cores.len() as u64, limits.max_dim as u64)?;
    if f.grids.len() != cores.len() || f.interp.len() != cores.len() {
        return Err(ProtoError::Inconsistent(format!(
            "{} grids and {} interpolations for {} cores",
            f.grids.len(),
            f.interp.len(),
            cores.len()
        )));
    }
    let grids = f
        .grids
        .iter()
        .map(|g| match g {
            Grid::Uniform { lo, hi, n } => GridW::Uniform {
                lo: *lo,
                hi: *hi,
                n: *n as u64,
            },
            Grid::Periodic { lo, hi, n } => GridW::Periodic {
                lo: *lo,
                hi: *hi,
                n: *n as u64,
            },
            Grid::Discrete { values } => GridW::Discrete {
                values: values.clone(),
            },
        })
        .collect();
    let interp = f
        .interp
        .iter()
        .map(|i| match i {
            Interp::Linear => 0,
            Interp::Cubic => 1,
        })
        .collect();
    let shapes = cores
        .iter()
        .map(|c| Ok((u32_of(c.r0)?, u32_of(c.n)?, u32_of(c.r1)?)))
        .collect::<Result<_>>()?;
    let values: usize = cores.iter().map(|c| c.data.len()).sum();
    if !limits.allow_non_finite && cores.iter().any(|c| c.data.iter().any(|v| !v.is_finite())) {
        return Err(ProtoError::Inconsistent(
            "model holds a non-finite core value".into(),
        ));
    }
    let h = ModelH {
        grids,
        interp,
        shapes,
    };
    let mut out = start(MODEL_MAGIC, MODEL_VERSION, MODEL_KIND, &h, 8 * values, limits)?;
    for c in cores {
        put_f64s(&mut out, &c.data);
    }
    Ok(out)
}

/// [`encode_model_with`] under [`Limits::default`].
pub fn encode_model(f: &TtFunction) -> Result<Vec<u8>> {
    encode_model_with(f, &Limits::default())
}

/// The content hash of a function: SHA3-256 of its model blob. O(parameters).
pub fn model_hash(f: &TtFunction) -> Result<ModelHash> {
    encode_model(f).map(|b| ModelHash::of(&b))
}

/// Decodes a model blob, checking sizes against `limits` before allocating and every
/// TT invariant after (ranks chain, grids match cores). O(parameters).
pub fn decode_model_with(bytes: &[u8], limits: &Limits) -> Result<TtFunction> {
    check_limit("model blob", bytes.len() as u64, limits.max_payload as u64)?;
    let mut r = Reader::new(bytes);
    let p = r.prefix(MODEL_MAGIC, MODEL_VERSION)?;
    if p.kind != MODEL_KIND {
        return Err(ProtoError::Malformed(format!(
            "model blob kind {}, expected {MODEL_KIND}",
            p.kind
        )));
    }
    let h: ModelH = r.header(limits)?;
    let d = h.shapes.len();
    check_limit("model dimension", d as u64, limits.max_dim as u64)?;
    if h.grids.len() != d || h.interp.len() != d || d == 0 {
        return Err(ProtoError::Inconsistent(format!(
            "{} grids and {} interpolations for {d} cores",
            h.grids.len(),
            h.interp.len()
        )));
    }
    // Total values first, so that the whole core data is checked against the bytes
    // present before any core is allocated.
    let total = h.shapes.iter().try_fold(0u64, |acc, &(a, n, b)| {
        (a as u64)
            .checked_mul(n as u64)
            .and_then(|x| x.checked_mul(b as u64))
            .and_then(|x| acc.checked_add(x))
    });
    let total = r.f64_count("model cores", total)?;
    if total * 8 != r.remaining() {
        return Err(ProtoError::Inconsistent(format!(
            "cores hold {total} values, {} bytes follow",
            r.remaining()
        )));
    }
    let mut cores = Vec::with_capacity(d);
    for &(a, n, b) in &h.shapes {
        let (a, n, b) = (a as usize, n as usize, b as usize);
        let data = r.f64s("model core", a * n * b)?;
        if !limits.allow_non_finite && data.iter().any(|v| !v.is_finite()) {
            return Err(ProtoError::Inconsistent(
                "model holds a non-finite core value".into(),
            ));
        }
        cores.push(Core::from_data(a, n, b, data).map_err(tt_error)?);
    }
    r.finish()?;
    let grids = h
        .grids
        .into_iter()
        .map(|g| match g {
            GridW::Uniform { lo, hi, n } => Grid::uniform(lo, hi, n as usize),
            GridW::Periodic { lo, hi, n } => Grid::periodic(lo, hi, n as usize),
            GridW::Discrete { values } => Grid::discrete(values),
        })
        .collect::<tt::Result<Vec<_>>>()
        .map_err(tt_error)?;
    let interp = h
        .interp
        .iter()
        .map(|&c| match c {
            0 => Ok(Interp::Linear),
            1 => Ok(Interp::Cubic),
            c => Err(ProtoError::Malformed(format!("unknown interpolation {c}"))),
        })
        .collect::<Result<Vec<_>>>()?;
    let tt = TensorTrain::new(cores).map_err(tt_error)?;
    TtFunction::new(tt, grids, interp).map_err(tt_error)
}

/// [`decode_model_with`] under [`Limits::default`].
pub fn decode_model(bytes: &[u8]) -> Result<TtFunction> {
    decode_model_with(bytes, &Limits::default())
}

fn tt_error(e: tt::TtError) -> ProtoError {
    ProtoError::Inconsistent(format!("model: {e}"))
}
