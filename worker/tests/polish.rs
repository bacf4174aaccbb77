//! The training policy's polish (`train_lookahead`): the kernel, and the worker's Polish
//! batches against it.
#![cfg(feature = "serve")]

use std::collections::BTreeMap;

use proto::{Ack, Array2, Batch, ErrorCode, JobSpec, KernelKind, Message, ModelPut, ModelRef, ModelRole};
use tt::{Grid, TensorTrain, TtFunction};
use worker::kernels;
use worker::service::{Service, POLISH_PARAM};
use worker::systems::build_system;
use worker::System;

fn reply(svc: &Service, m: Message) -> Message {
    proto::decode(&svc.handle(&proto::encode(&m).unwrap()).reply).unwrap()
}

/// Hard-move with 3 actuators on its default grids, a V of rank 1 that is not constant
/// (so some actuator is worth switching on), 6 states and starting actions on the grid
/// (every actuator on at its third acceleration node).
fn setup() -> (Box<dyn System>, TtFunction, Vec<f64>, Vec<f64>) {
    let params = BTreeMap::from([("actuators".to_string(), "3".to_string())]);
    let sys = build_system("hard-move", &params).unwrap();
    let grids = sys.state_grids();
    let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
    let mut tt = TensorTrain::constant(&sizes, 1.0).unwrap();
    for (k, c) in tt.cores_mut().iter_mut().enumerate() {
        let n = c.data.len() as f64;
        for (i, x) in c.data.iter_mut().enumerate() {
            // A bowl in each variable, its centre moved per variable.
            let t = i as f64 / n - 0.3 - 0.1 * k as f64;
            *x = -1.0 - 4.0 * t * t;
        }
    }
    let v = TtFunction::with_interp(tt, grids, tt::Interp::Linear).unwrap();
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let n = 6;
    let states: Vec<f64> = (0..n * ds)
        .map(|k| ((k * 7 % 9) as f64 / 9.0 - 0.45) * 0.4)
        .collect();
    let ag = sys.action_grids();
    let start: Vec<f64> = (0..n * da)
        .map(|k| {
            let g = &ag[k % da];
            g.node(2.min(g.len() - 1))
        })
        .collect();
    (sys, v, states, start)
}

fn q(sys: &dyn System, v: &TtFunction, states: &[f64], actions: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; states.len() / sys.state_dim()];
    kernels::backup(sys, v, states, actions, &mut out);
    out
}

#[test]
fn the_polish_kernel_improves_every_action_and_ignores_the_batch_split() {
    let (sys, v, states, start) = setup();
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let mut got = start.clone();
    kernels::polish(sys.as_ref(), &v, 2, &states, &mut got);
    assert_ne!(got, start, "the polish moved no action");
    let (q0, q1) = (
        q(sys.as_ref(), &v, &states, &start),
        q(sys.as_ref(), &v, &states, &got),
    );
    for (p, (a, b)) in q0.iter().zip(&q1).enumerate() {
        assert!(b >= a, "state {p}: {b} < {a}");
    }
    // Each state alone gives the same actions.
    for p in 0..states.len() / ds {
        let mut one = start[p * da..(p + 1) * da].to_vec();
        kernels::polish(sys.as_ref(), &v, 2, &states[p * ds..(p + 1) * ds], &mut one);
        assert_eq!(one, got[p * da..(p + 1) * da], "state {p}");
    }
    // Zero passes change nothing.
    let mut same = start.clone();
    kernels::polish(sys.as_ref(), &v, 0, &states, &mut same);
    assert_eq!(same, start);
}

#[test]
fn a_polish_batch_is_the_kernel_and_needs_its_job_setting() {
    let (sys, v, states, start) = setup();
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let n = states.len() / ds;
    let mut want = start.clone();
    kernels::polish(sys.as_ref(), &v, 2, &states, &mut want);
    let svc = Service::new("t", 1, 2);
    let job = |passes: Option<&str>| {
        let mut p = BTreeMap::from([("actuators".to_string(), "3".to_string())]);
        if let Some(x) = passes {
            p.insert(POLISH_PARAM.to_string(), x.to_string());
        }
        JobSpec::new("hard-move", p, vec![])
    };
    for bad in ["0", "65", "two"] {
        match reply(&svc, Message::JobPut(job(Some(bad)))) {
            Message::Error(e) => {
                assert_eq!(e.code, ErrorCode::BadParams);
                assert!(e.message.contains(POLISH_PARAM), "{bad}: {}", e.message);
            }
            other => panic!("{POLISH_PARAM} = {bad} accepted: {other:?}"),
        }
    }
    let put = ModelPut::new(proto::encode_model(&v).unwrap());
    let hash = put.hash;
    assert_eq!(
        reply(&svc, Message::ModelPut(put)),
        Message::Ack(Ack { id: hash })
    );
    let batch = |job_id, actions: Option<Vec<f64>>| {
        Message::Batch(Batch {
            job_id,
            batch_id: 1,
            kernel: KernelKind::Polish,
            models: vec![ModelRef {
                role: ModelRole::Value,
                hash,
            }],
            points: Array2::new(n, ds, states.clone()).unwrap().into(),
            actions: actions.map(|a| Array2::new(n, da, a).unwrap().into()),
        })
    };
    let (with, plain) = (job(Some("2")), job(None));
    let (with_id, plain_id) = (with.job_id, plain.job_id);
    for j in [with, plain] {
        assert!(matches!(reply(&svc, Message::JobPut(j)), Message::Ack(_)));
    }
    match reply(&svc, batch(with_id, Some(start.clone()))) {
        Message::Values(got) => {
            assert_eq!((got.values.rows(), got.values.cols()), (n, da));
            assert_eq!(got.values.data(), &want[..]);
        }
        other => panic!("expected values, got {other:?}"),
    }
    match reply(&svc, batch(plain_id, Some(start.clone()))) {
        Message::Error(e) => {
            assert_eq!(e.code, ErrorCode::BadParams);
            assert!(e.message.contains(POLISH_PARAM), "{}", e.message);
        }
        other => panic!("a job without {POLISH_PARAM} polished: {other:?}"),
    }
    match reply(&svc, batch(with_id, None)) {
        Message::Error(e) => assert_eq!(e.code, ErrorCode::Malformed, "{}", e.message),
        other => panic!("a Polish batch without actions ran: {other:?}"),
    }
}
