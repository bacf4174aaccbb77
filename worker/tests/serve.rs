//! The `ttpi-worker` binary against hostile and honest clients over zenoh loopback:
//! malformed, truncated, oversized, wrong-version and inconsistent requests get error
//! replies and the worker keeps serving; an honest exchange (job, model, batch) gives the
//! values of the in-process kernels bit for bit.

#![cfg(feature = "serve")]

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use proto::{
    Array2, Batch, ErrorCode, JobSpec, KernelKind, Message, ModelPut, ModelRef, ModelRole, WorkerHello,
};
use tt::{Grid, TensorTrain, TtFunction};
use worker::kernels;
use worker::net::NetArgs;
use worker::systems::build_system;

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn ask(s: &zenoh::Session, key: &str, payload: Vec<u8>) -> Option<Vec<u8>> {
    let replies = s
        .get(key)
        .payload(payload)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(10))
        .await
        .ok()?;
    let r = replies.recv_async().await.ok()?;
    Some(r.into_result().ok()?.payload().to_bytes().into_owned())
}

async fn ask_msg(s: &zenoh::Session, key: &str, payload: Vec<u8>) -> Message {
    let b = ask(s, key, payload).await.expect("a reply");
    proto::decode(&b).expect("the reply is a frame")
}

fn expect_error(m: &Message, code: ErrorCode, what: &str) {
    match m {
        Message::Error(e) => assert_eq!(e.code, code, "{what}: {}", e.message),
        other => panic!("{what}: expected an error reply, got {other:?}"),
    }
}

fn hello() -> Vec<u8> {
    proto::encode(&Message::Hello(WorkerHello {
        worker_id: "test".into(),
        protocol: proto::PROTOCOL_VERSION,
        threads: 0,
        in_flight: 0,
        capacity: 0,
    }))
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_error_replies_and_the_worker_keeps_serving() {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let cfg = NetArgs {
        listen: vec![ep.clone()],
        ..NetArgs::default()
    }
    .config(None, &[], &[])
    .unwrap();
    let s = worker::net::open(cfg, Duration::from_secs(20)).await.unwrap();
    let _w = Kill(
        Command::new(env!("CARGO_BIN_EXE_ttpi-worker"))
            .args(["--connect", &ep, "--id", "victim", "--threads", "1"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let key = "ttpi/work/victim";
    // Ready when its hello comes back.
    let t0 = Instant::now();
    loop {
        if let Some(b) = ask(&s, key, hello()).await {
            match proto::decode(&b).unwrap() {
                Message::Hello(h) => {
                    assert_eq!(h.worker_id, "victim");
                    assert_eq!(h.protocol, proto::PROTOCOL_VERSION);
                    break;
                }
                other => panic!("hello answered with {other:?}"),
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the worker never answered"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // Garbage, an empty payload, a truncated frame, a wrong version, an oversized claim.
    expect_error(
        &ask_msg(&s, key, b"hello there".to_vec()).await,
        ErrorCode::Malformed,
        "garbage",
    );
    expect_error(&ask_msg(&s, key, vec![]).await, ErrorCode::Malformed, "empty");
    let sys = build_system("hard-move", &BTreeMap::from([("actuators".into(), "3".into())])).unwrap();
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let n = 10;
    let states: Vec<f64> = (0..n * ds).map(|k| ((k * 37 % 19) as f64 / 19.0) - 0.5).collect();
    let actions: Vec<f64> = (0..n * da).map(|k| (k % 3) as f64).collect();
    let grids = sys.state_grids();
    let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
    // A non-trivial V: rank-1 TT of ones scaled, then perturbed by a sum (rank 2).
    let ones = TensorTrain::constant(&sizes, 1.5).unwrap();
    let v = TtFunction::with_interp(ones, grids.clone(), tt::Interp::Linear).unwrap();
    let blob = proto::encode_model(&v).unwrap();
    let put = ModelPut::new(blob);
    let hash = put.hash;
    let job_params = BTreeMap::from([("actuators".to_string(), "3".to_string())]);
    let job_id = JobSpec::content_id("hard-move", &job_params);
    let batch_at = |kernel, points: &[f64], actions: Option<Array2>| {
        proto::encode(&Message::Batch(Batch {
            job_id,
            batch_id: 7,
            kernel,
            models: vec![ModelRef {
                role: ModelRole::Value,
                hash,
            }],
            points: Array2::new(n, ds, points.to_vec()).unwrap().into(),
            actions: actions.map(Into::into),
        }))
        .unwrap()
    };
    let batch = |kernel, actions: Option<Array2>| batch_at(kernel, &states, actions);
    let good = batch(
        KernelKind::Backup,
        Some(Array2::new(n, da, actions.clone()).unwrap()),
    );
    expect_error(
        &ask_msg(&s, key, good[..good.len() - 5].to_vec()).await,
        ErrorCode::Malformed,
        "truncated",
    );
    let mut v2 = good.clone();
    v2[4] = 1; // a version-1 peer
    expect_error(&ask_msg(&s, key, v2).await, ErrorCode::Version, "wrong version");
    // Oversized: a header declaring 2^40 points (the bytes are not there either).
    let mut big = good.clone();
    let hlen = u32::from_le_bytes(big[8..12].try_into().unwrap()) as usize;
    // n_points is the u64 right before the two u32 dims and the two (empty) bit-width
    // lists that end the header.
    let at = 12 + hlen - 32;
    big[at..at + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    expect_error(&ask_msg(&s, key, big).await, ErrorCode::Malformed, "oversized");
    // A system name over the string limit.
    let long = proto::encode(&Message::JobPut(JobSpec::new(
        &"x".repeat(100),
        BTreeMap::new(),
        vec![],
    )))
    .unwrap();
    expect_error(
        &ask_msg(&s, key, long).await,
        ErrorCode::UnknownSystem,
        "unknown system",
    );
    // A frame a worker does not take.
    let reply_frame = proto::encode(&Message::Ack(proto::Ack { id: job_id })).unwrap();
    expect_error(
        &ask_msg(&s, key, reply_frame).await,
        ErrorCode::Malformed,
        "ack to a worker",
    );

    // A batch before its job and model: Missing, naming both.
    match ask_msg(&s, key, good.clone()).await {
        Message::Missing(m) => {
            assert!(m.job);
            assert_eq!(m.models, vec![hash]);
        }
        other => panic!("expected Missing, got {other:?}"),
    }
    // Bad parameters, then the real job and model.
    let job = |params: BTreeMap<String, String>| {
        proto::encode(&Message::JobPut(JobSpec::new("hard-move", params, vec![]))).unwrap()
    };
    let bad = job(BTreeMap::from([("actuators".into(), "lots".into())]));
    expect_error(
        &ask_msg(&s, key, bad).await,
        ErrorCode::BadParams,
        "bad parameters",
    );
    let ok = job(job_params.clone());
    assert_eq!(
        ask_msg(&s, key, ok).await,
        Message::Ack(proto::Ack { id: job_id })
    );
    // Another client re-sends the job id with other parameters (4 actuators): the id is
    // the digest of the content, so the worker refuses it and keeps the real job.
    let mut forged = job(BTreeMap::from([("actuators".into(), "4".into())]));
    forged[12..44].copy_from_slice(&job_id.0);
    expect_error(
        &ask_msg(&s, key, forged).await,
        ErrorCode::Malformed,
        "forged job id",
    );
    // A model blob cut short (its hash announced right), and one whose hash is wrong.
    let short = put.blob[..put.blob.len() - 8].to_vec();
    let corrupt = proto::encode(&Message::ModelPut(ModelPut::new(short))).unwrap();
    expect_error(
        &ask_msg(&s, key, corrupt).await,
        ErrorCode::Malformed,
        "truncated model",
    );
    let mut lying = proto::encode(&Message::ModelPut(put.clone())).unwrap();
    lying[12] ^= 1; // the first byte of the announced hash
    expect_error(
        &ask_msg(&s, key, lying).await,
        ErrorCode::Malformed,
        "model hash mismatch",
    );
    let m = proto::encode(&Message::ModelPut(put)).unwrap();
    assert_eq!(ask_msg(&s, key, m).await, Message::Ack(proto::Ack { id: hash }));
    // Inconsistent with the job: wrong action width; a Policy batch with a value model.
    let wrong = batch(KernelKind::Backup, Some(Array2::new(n, 1, vec![0.0; n]).unwrap()));
    expect_error(
        &ask_msg(&s, key, wrong).await,
        ErrorCode::Malformed,
        "action width",
    );
    expect_error(
        &ask_msg(&s, key, batch(KernelKind::Policy, None)).await,
        ErrorCode::Malformed,
        "policy without advantage",
    );

    // Still serving: the honest batch gives the in-process values bit for bit.
    let mut want = vec![0.0; n];
    kernels::backup(sys.as_ref(), &v, &states, &actions, &mut want);
    match ask_msg(&s, key, good).await {
        Message::Values(got) => {
            assert_eq!((got.job_id, got.batch_id), (job_id, 7));
            assert_eq!(got.values.data(), &want[..]);
        }
        other => panic!("expected values, got {other:?}"),
    }
    // Finite points far out of range overflow the dynamics: a bad-input error naming
    // the point, not an internal one.
    for x in [1e308, -1e308] {
        let far = vec![x; n * ds];
        let f = batch_at(
            KernelKind::Backup,
            &far,
            Some(Array2::new(n, da, actions.clone()).unwrap()),
        );
        let reply = ask_msg(&s, key, f).await;
        expect_error(&reply, ErrorCode::Malformed, "points at 1e308");
        let Message::Error(e) = reply else { unreachable!() };
        assert!(e.message.contains("point 0"), "{}", e.message);
    }

    // Points and actions as grid-node indices: the values of the same points sent as
    // coordinates, bit for bit; an index past its grid's end is a bad-input error.
    let action_grids = sys.action_grids();
    let (mut idx, mut acts_idx) = (vec![], vec![]);
    for p in 0..n {
        for (j, g) in grids.iter().enumerate() {
            idx.push(((p * 7 + j * 3) % g.len()) as u16);
        }
        for (j, g) in action_grids.iter().enumerate() {
            acts_idx.push(((p + j) % g.len()) as u16);
        }
    }
    let coords = |idx: &[u16], grids: &[Grid]| -> Vec<f64> {
        idx.iter()
            .enumerate()
            .map(|(k, &i)| grids[k % grids.len()].node(i as usize))
            .collect()
    };
    let (on_grid, on_grid_actions) = (coords(&idx, &grids), coords(&acts_idx, &action_grids));
    let node_batch = |kernel, idx: Vec<u16>| {
        proto::encode(&Message::Batch(Batch {
            job_id,
            batch_id: 8,
            kernel,
            models: vec![ModelRef {
                role: ModelRole::Value,
                hash,
            }],
            points: proto::Columns::Nodes(proto::NodeArray::new(n, ds, idx).unwrap()),
            actions: Some(proto::Columns::Nodes(
                proto::NodeArray::new(n, da, acts_idx.clone()).unwrap(),
            )),
        }))
        .unwrap()
    };
    let mut want = vec![0.0; n];
    kernels::advantage(sys.as_ref(), &v, &on_grid, &on_grid_actions, &mut want);
    match ask_msg(&s, key, node_batch(KernelKind::Advantage, idx.clone())).await {
        Message::Values(got) => assert_eq!(got.values.data(), &want[..]),
        other => panic!("expected values, got {other:?}"),
    }
    let mut past = idx.clone();
    past[ds + 1] = grids[1].len() as u16;
    let reply = ask_msg(&s, key, node_batch(KernelKind::Advantage, past)).await;
    expect_error(&reply, ErrorCode::Malformed, "node index past the grid");
    let Message::Error(e) = reply else { unreachable!() };
    assert!(e.message.contains("row 1, column 1"), "{}", e.message);
    let _ = tokio::time::timeout(Duration::from_secs(3), s.close()).await;
}
