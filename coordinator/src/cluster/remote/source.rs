//! A batch request as the pool sees it: its points (coordinates or grid nodes), the
//! frame of each batch, and where each reply's values go.

use std::sync::Mutex;

use proto::{Array2, Batch, Columns, Digest, KernelKind, Message, ModelRef, NodeArray};

use super::super::pool::BatchSource;

/// A request's points as the caller gave them.
pub(super) enum Points<'a> {
    /// States `n x ds` and, for kernels that take them, actions `n x da`.
    Coords {
        states: &'a [f64],
        ds: usize,
        actions: Option<(&'a [f64], usize)>,
    },
    /// Grid-node indices `n x (ds + da)`: each row its state's nodes, then its action's.
    Nodes { idx: &'a [u32], ds: usize },
}

pub(super) type LocalFn<'a> = &'a (dyn Fn(usize, usize, &mut [f64]) -> Result<(), String> + Sync);

/// One request as the pool sees it.
pub(super) struct Source<'a> {
    pub(super) job_id: Digest,
    pub(super) kernel: KernelKind,
    pub(super) model: ModelRef,
    /// Points in the request.
    pub(super) n: usize,
    pub(super) points: Points<'a>,
    pub(super) out: Mutex<&'a mut [f64]>,
    /// Values per point.
    pub(super) cols: usize,
    pub(super) local: LocalFn<'a>,
}

impl BatchSource for Source<'_> {
    fn points(&self) -> usize {
        self.n
    }

    fn kernel(&self) -> KernelKind {
        self.kernel
    }

    fn frame(&self, batch_id: u64, start: usize, n: usize) -> Result<Vec<u8>, String> {
        let e = |e: proto::ProtoError| e.to_string();
        let (points, actions) = match self.points {
            Points::Coords { states, ds, actions } => {
                let pts = states[start * ds..(start + n) * ds].to_vec();
                let actions = match actions {
                    Some((a, da)) if da > 0 => Some(
                        Array2::new(n, da, a[start * da..(start + n) * da].to_vec())
                            .map_err(e)?
                            .into(),
                    ),
                    _ => None,
                };
                (Array2::new(n, ds, pts).map_err(e)?.into(), actions)
            }
            Points::Nodes { idx, ds } => {
                let d = idx.len() / self.n;
                let (mut s, mut a) = (Vec::with_capacity(n * ds), Vec::with_capacity(n * (d - ds)));
                // The caller checked every grid has at most 2^16 nodes.
                for row in idx[start * d..(start + n) * d].chunks_exact(d) {
                    s.extend(row[..ds].iter().map(|&i| i as u16));
                    a.extend(row[ds..].iter().map(|&i| i as u16));
                }
                let actions = if d > ds {
                    Some(Columns::Nodes(NodeArray::new(n, d - ds, a).map_err(e)?))
                } else {
                    None
                };
                (Columns::Nodes(NodeArray::new(n, ds, s).map_err(e)?), actions)
            }
        };
        proto::encode(&Message::Batch(Batch {
            job_id: self.job_id,
            batch_id,
            kernel: self.kernel,
            models: vec![self.model],
            points,
            actions,
        }))
        .map_err(|e| format!("batch frame: {e}"))
    }

    fn accept(&self, reply: &Message, batch_id: u64, start: usize, n: usize) -> Result<(), String> {
        match reply {
            Message::Values(v) => {
                if v.job_id != self.job_id || v.batch_id != batch_id {
                    return Err(format!(
                        "values for job {} batch {}, expected job {} batch {batch_id}",
                        v.job_id, v.batch_id, self.job_id
                    ));
                }
                if v.values.rows() != n || v.values.cols() != self.cols {
                    return Err(format!(
                        "values of shape ({}, {}), expected ({n}, {})",
                        v.values.rows(),
                        v.values.cols(),
                        self.cols
                    ));
                }
                let mut out = self.out.lock().map_err(|_| "output poisoned".to_string())?;
                out[start * self.cols..(start + n) * self.cols].copy_from_slice(v.values.data());
                Ok(())
            }
            Message::Error(e) => Err(format!("error reply ({:?}): {}", e.code, e.message)),
            other => Err(format!("unexpected {} reply", proto::codec::kind_name(other))),
        }
    }

    fn local(&self, start: usize, n: usize) -> Result<(), String> {
        let mut out = self.out.lock().map_err(|_| "output poisoned".to_string())?;
        (self.local)(start, n, &mut out[start * self.cols..(start + n) * self.cols])
    }
}
