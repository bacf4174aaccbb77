//! The frames of cross jobs (kinds 16 and 17; [`crate::cross_job`]).
//!
//! Pivots travel as one bit-packed node array (as a batch's grid points): bond `b`'s
//! `r_b` pivots in order, each a full multi-index of `d` nodes (its row pivot's `b + 1`
//! nodes, then its column pivot's `d - 1 - b`).

use bincode::{Decode, Encode};
use tt::cross::Pivots;

use super::bytes::{bit_widths, packed_len, put_packed, Reader};
use super::model::{decode_model_with, encode_model_with};
use crate::cross_job::{
    check_pivots, keep_code, keep_of, termination_code, termination_of, CrossQuery, CrossReply, CrossSpec,
};
use crate::error::{check_limit, ProtoError, Result};
use crate::hash::Digest;
use crate::limits::Limits;
use crate::message::{KernelKind, ModelRef, ModelRole};

#[derive(Encode, Decode)]
pub(super) struct SpecW {
    tol: f64,
    pivot_margin: f64,
    min_pivot_margin: f64,
    max_rank: u64,
    max_evals: u64,
    max_sweeps: u64,
    holdout: u64,
    seed: u64,
    rook_passes: u64,
    expected_evals: u64,
    error_search: u64,
    error_search_gate: f64,
    error_search_cycles: u64,
    error_search_probes: u64,
    bond_order: u8,
    growth_divisor: u64,
    mid_sweep_stop: bool,
}

/// The pivots' shape: grid sizes (empty: no pivots), pivots per bond, bit width per
/// variable.
#[derive(Encode, Decode)]
pub(super) struct PivotsW {
    sizes: Vec<u64>,
    ranks: Vec<u32>,
    bits: Vec<u8>,
}

#[derive(Encode, Decode)]
pub(super) struct CrossQueryH {
    job_id: [u8; 32],
    batch_id: u64,
    kernel: u8,
    models: Vec<(u8, [u8; 32])>,
    spec: SpecW,
    warm: PivotsW,
    keep: u8,
}

#[derive(Encode, Decode)]
pub(super) struct CrossReplyH {
    job_id: [u8; 32],
    batch_id: u64,
    busy_nanos: u64,
    evals: u64,
    calls: u64,
    termination: u8,
    sweeps: u64,
    pivot_error: f64,
    holdout_error: Option<f64>,
    search_error: Option<f64>,
    search_evals: u64,
    policy_queries: u64,
    kept: Option<[u8; 32]>,
    pivots: PivotsW,
    model_len: u64,
}

fn spec_w(s: &CrossSpec) -> SpecW {
    SpecW {
        tol: s.tol,
        pivot_margin: s.pivot_margin,
        min_pivot_margin: s.min_pivot_margin,
        max_rank: s.max_rank,
        max_evals: s.max_evals,
        max_sweeps: s.max_sweeps,
        holdout: s.holdout,
        seed: s.seed,
        rook_passes: s.rook_passes,
        expected_evals: s.expected_evals,
        error_search: s.error_search,
        error_search_gate: s.error_search_gate,
        error_search_cycles: s.error_search_cycles,
        error_search_probes: s.error_search_probes,
        bond_order: s.bond_order,
        growth_divisor: s.growth_divisor,
        mid_sweep_stop: s.mid_sweep_stop,
    }
}

fn spec_of(w: SpecW) -> CrossSpec {
    CrossSpec {
        tol: w.tol,
        pivot_margin: w.pivot_margin,
        min_pivot_margin: w.min_pivot_margin,
        max_rank: w.max_rank,
        max_evals: w.max_evals,
        max_sweeps: w.max_sweeps,
        holdout: w.holdout,
        seed: w.seed,
        rook_passes: w.rook_passes,
        expected_evals: w.expected_evals,
        error_search: w.error_search,
        error_search_gate: w.error_search_gate,
        error_search_cycles: w.error_search_cycles,
        error_search_probes: w.error_search_probes,
        bond_order: w.bond_order,
        growth_divisor: w.growth_divisor,
        mid_sweep_stop: w.mid_sweep_stop,
    }
}

/// The pivots as node rows (bond by bond), with their shape. O(pivots).
fn pivot_rows(p: Option<&Pivots>) -> (PivotsW, Vec<u16>) {
    let Some(p) = p else {
        return (
            PivotsW {
                sizes: vec![],
                ranks: vec![],
                bits: vec![],
            },
            vec![],
        );
    };
    let d = p.dim();
    let mut nodes = Vec::new();
    let mut ranks = Vec::with_capacity(d.saturating_sub(1));
    for (b, (rows, cols)) in p.rows.iter().zip(&p.cols).enumerate() {
        let (lw, rw) = (b + 1, d - 1 - b);
        let r = rows.len() / lw;
        ranks.push(r as u32);
        for a in 0..r {
            // Indices were checked below 2^16 (check_pivots).
            nodes.extend(rows[a * lw..(a + 1) * lw].iter().map(|&i| i as u16));
            nodes.extend(
                cols.get(a * rw..(a + 1) * rw)
                    .unwrap_or(&[])
                    .iter()
                    .map(|&i| i as u16),
            );
        }
    }
    let bits = bit_widths(&nodes, d.max(1));
    (
        PivotsW {
            sizes: p.sizes.iter().map(|&n| n as u64).collect(),
            ranks,
            bits,
        },
        nodes,
    )
}

fn pivots_len(w: &PivotsW) -> usize {
    let rows: u64 = w.ranks.iter().map(|&r| u64::from(r)).sum();
    packed_len(rows, &w.bits).unwrap_or(u64::MAX) as usize
}

/// Reads the pivots `w` announces from `r` (None when `w` is empty). Checks the shape
/// against `limits` before reading and every index against its grid after.
fn read_pivots(r: &mut Reader, w: PivotsW, limits: &Limits) -> Result<Option<Pivots>> {
    if w.sizes.is_empty() {
        if !w.ranks.is_empty() || !w.bits.is_empty() {
            return Err(ProtoError::Inconsistent("pivot ranks without grid sizes".into()));
        }
        return Ok(None);
    }
    let d = w.sizes.len();
    check_limit("pivot dimension", d as u64, limits.max_dim as u64)?;
    if d < 2 || w.ranks.len() != d - 1 || w.bits.len() != d {
        return Err(ProtoError::Inconsistent(format!(
            "{} pivot ranks and {} bit widths for {d} variables",
            w.ranks.len(),
            w.bits.len()
        )));
    }
    let rows: u64 = w.ranks.iter().map(|&r| u64::from(r)).sum();
    let nodes = r.packed_array("pivots", rows, &w.bits, limits)?;
    let sizes: Vec<usize> = w.sizes.iter().map(|&n| n as usize).collect();
    let mut p = Pivots {
        sizes: sizes.clone(),
        rows: Vec::with_capacity(d - 1),
        cols: Vec::with_capacity(d - 1),
    };
    let mut at = nodes.data().chunks_exact(d);
    for (b, &rank) in w.ranks.iter().enumerate() {
        let (mut rs, mut cs) = (Vec::new(), Vec::new());
        for _ in 0..rank {
            let x = at.next().expect("rows counted above");
            rs.extend(x[..=b].iter().map(|&i| u32::from(i)));
            cs.extend(x[b + 1..].iter().map(|&i| u32::from(i)));
        }
        p.rows.push(rs);
        p.cols.push(cs);
    }
    p.validate(&sizes)
        .map_err(|e| ProtoError::Inconsistent(format!("pivots: {e}")))?;
    Ok(Some(p))
}

pub(super) fn encode_query(q: &CrossQuery, limits: &Limits) -> Result<(CrossQueryH, Vec<u16>)> {
    if let Some(p) = &q.warm {
        check_pivots(p, limits)?;
    }
    let (warm, nodes) = pivot_rows(q.warm.as_ref());
    Ok((
        CrossQueryH {
            job_id: q.job_id.0,
            batch_id: q.batch_id,
            kernel: q.kernel.code(),
            models: q.models.iter().map(|m| (m.role.code(), m.hash.0)).collect(),
            spec: spec_w(&q.spec),
            warm,
            keep: keep_code(q.keep),
        },
        nodes,
    ))
}

/// Appends a query's bulk (its packed warm pivots, if any).
pub(super) fn query_bulk(h: &CrossQueryH, nodes: &[u16], out: &mut Vec<u8>) {
    if !h.warm.sizes.is_empty() {
        put_packed(out, nodes, &h.warm.bits);
    }
}

/// Bytes of a query's bulk.
pub(super) fn query_bulk_len(h: &CrossQueryH) -> usize {
    if h.warm.sizes.is_empty() {
        0
    } else {
        pivots_len(&h.warm)
    }
}

pub(super) fn decode_query(r: &mut Reader, limits: &Limits) -> Result<CrossQuery> {
    let h: CrossQueryH = r.header(limits)?;
    check_limit(
        "model reference count",
        h.models.len() as u64,
        limits.max_items as u64,
    )?;
    let models = h
        .models
        .into_iter()
        .map(|(role, hash)| {
            Ok(ModelRef {
                role: ModelRole::from_code(role)?,
                hash: Digest(hash),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let warm = read_pivots(r, h.warm, limits)?;
    let keep = keep_of(h.keep)?;
    Ok(CrossQuery {
        job_id: Digest(h.job_id),
        batch_id: h.batch_id,
        kernel: KernelKind::from_code(h.kernel)?,
        models,
        spec: spec_of(h.spec),
        warm,
        keep,
    })
}

/// A reply's header, its packed pivots and its model blob (the bulk, in that order).
pub(super) fn encode_reply(c: &CrossReply, limits: &Limits) -> Result<(CrossReplyH, Vec<u16>, Vec<u8>)> {
    check_pivots(&c.pivots, limits)?;
    let (pivots, nodes) = pivot_rows(Some(&c.pivots));
    let model = encode_model_with(&c.tt, limits)?;
    Ok((
        CrossReplyH {
            job_id: c.job_id.0,
            batch_id: c.batch_id,
            busy_nanos: c.busy_nanos,
            evals: c.evals,
            calls: c.calls,
            termination: termination_code(c.termination),
            sweeps: c.sweeps,
            pivot_error: c.pivot_error,
            holdout_error: c.holdout_error,
            search_error: c.search_error,
            search_evals: c.search_evals,
            policy_queries: c.policy_queries,
            kept: c.kept.map(|h| h.0),
            pivots,
            model_len: model.len() as u64,
        },
        nodes,
        model,
    ))
}

/// Bytes of a reply's bulk.
pub(super) fn reply_bulk_len(h: &CrossReplyH) -> usize {
    pivots_len(&h.pivots).saturating_add(h.model_len as usize)
}

/// Appends a reply's bulk: packed pivots, then the model blob.
pub(super) fn reply_bulk(h: &CrossReplyH, nodes: &[u16], model: &[u8], out: &mut Vec<u8>) {
    put_packed(out, nodes, &h.pivots.bits);
    out.extend_from_slice(model);
}

pub(super) fn decode_reply(r: &mut Reader, limits: &Limits) -> Result<CrossReply> {
    let h: CrossReplyH = r.header(limits)?;
    let termination = termination_of(h.termination)?;
    let Some(pivots) = read_pivots(r, h.pivots, limits)? else {
        return Err(ProtoError::Inconsistent("a cross reply without pivots".into()));
    };
    check_limit("cross model", h.model_len, limits.max_payload as u64)?;
    let blob = r.take(h.model_len as usize, "cross model")?;
    let tt = decode_model_with(blob, limits)?;
    if tt.tt.sizes() != pivots.sizes {
        return Err(ProtoError::Inconsistent(format!(
            "a TT of sizes {:?} with pivots for {:?}",
            tt.tt.sizes(),
            pivots.sizes
        )));
    }
    Ok(CrossReply {
        job_id: Digest(h.job_id),
        batch_id: h.batch_id,
        busy_nanos: h.busy_nanos,
        tt,
        pivots,
        evals: h.evals,
        calls: h.calls,
        termination,
        sweeps: h.sweeps,
        pivot_error: h.pivot_error,
        holdout_error: h.holdout_error,
        search_error: h.search_error,
        search_evals: h.search_evals,
        policy_queries: h.policy_queries,
        kept: h.kept.map(Digest),
    })
}

#[cfg(test)]
mod tests {
    use tt::cross::{cross, CrossOptions, Termination};
    use tt::{Grid, Interp, TtFunction};

    use crate::{
        decode, encode, CrossQuery, CrossReply, CrossSpec, Digest, KernelKind, Message, ModelRef, ModelRole,
    };

    /// A real cross's result (so the pivots have the shapes a cross makes).
    fn small_cross() -> (TtFunction, tt::cross::Pivots, tt::cross::CrossResult) {
        let sizes = [7usize, 2, 5, 3];
        let f = |idx: &[u32], out: &mut [f64]| {
            for (o, x) in out.iter_mut().zip(idx.chunks_exact(4)) {
                *o = 1.0
                    + x.iter()
                        .enumerate()
                        .map(|(k, &i)| (k as f64 + 1.0) * f64::from(i))
                        .sum::<f64>()
                        .sin();
            }
            Ok(())
        };
        let res = cross(
            &sizes,
            f,
            &CrossOptions {
                tol: 1e-8,
                holdout: 50,
                ..CrossOptions::default()
            },
        )
        .unwrap();
        let grids: Vec<Grid> = sizes
            .iter()
            .map(|&n| Grid::uniform(0.0, 1.0, n).unwrap())
            .collect();
        let tt = TtFunction::new(res.tt.clone(), grids, vec![Interp::Linear; 4]).unwrap();
        (tt, res.pivots.clone(), res)
    }

    fn query(warm: Option<tt::cross::Pivots>) -> CrossQuery {
        CrossQuery {
            job_id: Digest([3; 32]),
            batch_id: 9,
            kernel: KernelKind::Advantage,
            models: vec![ModelRef {
                role: ModelRole::Value,
                hash: Digest([5; 32]),
            }],
            spec: CrossSpec::of(&CrossOptions {
                tol: 1e-4,
                seed: 77,
                expected_evals: 1234,
                ..CrossOptions::default()
            }),
            warm,
            keep: Some(Interp::Cubic),
        }
    }

    #[test]
    fn cross_queries_and_replies_round_trip() {
        let (tt, pivots, res) = small_cross();
        for q in [query(None), query(Some(pivots.clone()))] {
            let m = Message::CrossQuery(q);
            assert_eq!(decode(&encode(&m).unwrap()).unwrap(), m);
        }
        let back = query(None).spec.options(Some(pivots.clone()));
        assert_eq!((back.tol, back.seed, back.expected_evals), (1e-4, 77, 1234));
        assert_eq!(back.initial_pivots.as_ref(), Some(&pivots));
        let reply = Message::CrossReply(CrossReply {
            job_id: Digest([3; 32]),
            batch_id: 9,
            busy_nanos: 42,
            tt,
            pivots,
            evals: res.evals as u64,
            calls: res.calls as u64,
            termination: Termination::MaxRank,
            sweeps: res.sweeps as u64,
            pivot_error: res.pivot_error,
            holdout_error: res.holdout_error,
            search_error: None,
            search_evals: 0,
            policy_queries: 11,
            kept: Some(Digest([9; 32])),
        });
        let bytes = encode(&reply).unwrap();
        assert_eq!(decode(&bytes).unwrap(), reply);
        // Cut anywhere: an error, never a panic or a shorter message.
        for cut in [bytes.len() - 1, bytes.len() - 9, bytes.len() / 2, 40] {
            assert!(decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn bad_pivots_and_budgets_are_refused() {
        let (_, mut pivots, _) = small_cross();
        // An index past its grid: refused by the decoder (the encoder packs it fine).
        pivots.rows[0][0] = 7;
        let bytes = encode(&Message::CrossQuery(query(Some(pivots)))).unwrap();
        let e = decode(&bytes).unwrap_err().to_string();
        assert!(e.contains("pivots") && e.contains("out of range"), "{e}");
        let mut q = query(None);
        q.spec.max_evals = 1 << 40;
        let e = encode(&Message::CrossQuery(q)).unwrap_err().to_string();
        assert!(e.contains("max_evals"), "{e}");
        let mut q = query(None);
        q.spec.bond_order = 2;
        assert!(encode(&Message::CrossQuery(q)).is_err());
    }
}
