//! Shared by the integration tests: one sample of every message, a sample model, and a
//! raw frame builder for hand-made (hostile) inputs.
#![allow(dead_code)]

use std::collections::BTreeMap;

use proto::*;
use tt::{Core, Grid, Interp, TensorTrain, TtFunction};

/// A digest made from a number, for tests that need many distinct ids.
pub fn dg(n: u64) -> Digest {
    let mut b = [0xa5; 32];
    b[..8].copy_from_slice(&n.to_le_bytes());
    Digest(b)
}

pub fn arr(rows: usize, cols: usize, seed: f64) -> Array2 {
    let data = (0..rows * cols).map(|k| seed + k as f64 * 0.25 - 1.0).collect();
    Array2::new(rows, cols, data).unwrap()
}

/// A 3-variable function over a uniform, a periodic and a discrete grid, ranks (1,2,3,1).
pub fn sample_function() -> TtFunction {
    let sizes = [4, 5, 3];
    let ranks = [1, 2, 3, 1];
    let cores = (0..3)
        .map(|k| {
            Core::from_fn(ranks[k], sizes[k], ranks[k + 1], |a, i, b| {
                ((a * 7 + i * 3 + b * 5 + k) as f64).sin()
            })
        })
        .collect();
    let grids = vec![
        Grid::uniform(-1.0, 2.0, 4).unwrap(),
        Grid::periodic(0.0, std::f64::consts::TAU, 5).unwrap(),
        Grid::discrete(vec![0.0, 1.0, 3.5]).unwrap(),
    ];
    TtFunction::new(
        TensorTrain::new(cores).unwrap(),
        grids,
        vec![Interp::Linear, Interp::Cubic, Interp::Linear],
    )
    .unwrap()
}

/// One message of every kind, with non-trivial contents.
pub fn samples() -> Vec<Message> {
    let blob = encode_model(&sample_function()).unwrap();
    let v = ModelRef {
        role: ModelRole::Value,
        hash: ModelHash::of(&blob),
    };
    let a = ModelRef {
        role: ModelRole::Advantage,
        hash: dg(0x0123_4567_89ab_cdef),
    };
    let mut params = BTreeMap::new();
    params.insert("gamma".to_string(), "0.99".to_string());
    params.insert("n".to_string(), "3".to_string());
    params.insert("targets".to_string(), "1,2,3".to_string());
    vec![
        Message::Hello(WorkerHello {
            worker_id: "host-1.pid42".into(),
            protocol: PROTOCOL_VERSION,
            threads: 8,
            in_flight: 2,
            capacity: 4,
        }),
        Message::JobPut(JobSpec::new("hard_move", params, vec![v, a])),
        Message::ModelPut(ModelPut::new(blob)),
        Message::Batch(Batch {
            job_id: dg(17),
            batch_id: 3,
            kernel: KernelKind::Backup,
            models: vec![v],
            points: arr(5, 3, 0.5).into(),
            actions: Some(arr(5, 2, -3.0).into()),
        }),
        Message::Batch(Batch {
            job_id: dg(17),
            batch_id: 4,
            kernel: KernelKind::Policy,
            models: vec![a, v],
            points: arr(2, 7, 1.0).into(),
            actions: None,
        }),
        Message::Batch(Batch {
            job_id: dg(17),
            batch_id: 5,
            kernel: KernelKind::Advantage,
            models: vec![v],
            points: proto::Columns::Nodes(
                proto::NodeArray::new(3, 3, vec![0, 1, 2, 65535, 4, 5, 6, 7, 300]).unwrap(),
            ),
            actions: Some(arr(3, 2, 0.25).into()),
        }),
        Message::Cancel(Cancel {
            job_id: dg(17),
            batch_id: Some(3),
        }),
        Message::Cancel(Cancel {
            job_id: dg(18),
            batch_id: None,
        }),
        Message::Values(Values {
            job_id: dg(17),
            batch_id: 3,
            busy_nanos: 12345,
            values: arr(5, 1, 2.0),
        }),
        Message::Missing(Missing {
            job_id: dg(17),
            job: true,
            models: vec![v.hash, a.hash],
        }),
        Message::Error(ErrorReply::new(
            dg(17),
            3,
            ErrorCode::KernelFailed,
            "dynamics diverged\nat step 4",
        )),
        Message::Error(ErrorReply::new(
            dg(1),
            2,
            ErrorCode::Other(999),
            "from a newer peer",
        )),
        Message::Ack(Ack { id: v.hash }),
        Message::PolicyQuery(PolicyQuery {
            states: arr(3, 4, 0.0),
        }),
        Message::PolicyReply(PolicyReply {
            actions: arr(3, 2, 9.0),
        }),
    ]
}

/// A frame from raw parts: prefix with `kind`, `header` bytes as given, zero padding, `bulk`.
pub fn raw_frame(kind: u8, header: &[u8], bulk: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(b"TTPI");
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.push(kind);
    out.push(0);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    while out.len() % 8 != 0 {
        out.push(0);
    }
    out.extend_from_slice(bulk);
    out
}

/// Little-endian bytes of several u64 (for hand-made headers).
pub fn u64s(xs: &[u64]) -> Vec<u8> {
    xs.iter().flat_map(|x| x.to_le_bytes()).collect()
}
