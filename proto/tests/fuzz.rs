//! Property tests: arbitrary valid messages and models round-trip; arbitrary or mutated
//! bytes never make a decoder panic.

mod common;

use std::collections::BTreeMap;

use proptest::prelude::*;
use proto::*;
use tt::{Core, Grid, Interp, TensorTrain, TtFunction};

fn finite() -> impl Strategy<Value = f64> {
    prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO
}

fn array(max_rows: usize, cols: std::ops::Range<usize>) -> impl Strategy<Value = Array2> {
    (0..max_rows, cols).prop_flat_map(|(r, c)| {
        prop::collection::vec(finite(), r * c).prop_map(move |d| Array2::new(r, c, d).unwrap())
    })
}

fn id() -> impl Strategy<Value = String> {
    "[a-zA-Z0-9._é-]{1,20}"
}

fn refs() -> impl Strategy<Value = Vec<ModelRef>> {
    (any::<Option<u64>>(), any::<Option<u64>>(), any::<bool>()).prop_map(|(v, a, swap)| {
        let mut r: Vec<ModelRef> = [(ModelRole::Value, v), (ModelRole::Advantage, a)]
            .into_iter()
            .filter_map(|(role, h)| {
                h.map(|h| ModelRef {
                    role,
                    hash: common::dg(h),
                })
            })
            .collect();
        if swap {
            r.reverse();
        }
        r
    })
}

fn kernel() -> impl Strategy<Value = KernelKind> {
    prop_oneof![
        Just(KernelKind::Backup),
        Just(KernelKind::Advantage),
        Just(KernelKind::Dynamics),
        Just(KernelKind::Policy),
        Just(KernelKind::BackupMax),
        Just(KernelKind::AdvantageNoisy),
        Just(KernelKind::Polish)
    ]
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (id(), any::<u16>(), any::<u32>(), any::<u32>(), any::<u32>()).prop_map(|(w, p, t, i, c)| {
            Message::Hello(WorkerHello {
                worker_id: w,
                protocol: p,
                threads: t,
                in_flight: i,
                capacity: c,
            })
        }),
        (
            any::<u64>(),
            id(),
            prop::collection::btree_map("[a-z][a-z0-9_]{0,8}", "[ -~]{0,30}", 0..8),
            refs()
        )
            .prop_map(|(_, s, p, m)| Message::JobPut(JobSpec::new(
                &s,
                p.into_iter().collect::<BTreeMap<_, _>>(),
                m
            ))),
        prop::collection::vec(any::<u8>(), 0..200).prop_map(|b| Message::ModelPut(ModelPut::new(b))),
        (
            any::<u64>(),
            any::<u64>(),
            kernel(),
            refs(),
            array(6, 1..5),
            any::<bool>(),
            1..4usize
        )
            .prop_flat_map(|(j, b, k, m, p, with_actions, ad)| {
                let n = p.rows();
                let actions = if with_actions {
                    prop::collection::vec(finite(), n * ad)
                        .prop_map(move |d| Some(Array2::new(n, ad, d).unwrap().into()))
                        .boxed()
                } else {
                    Just(None).boxed()
                };
                actions.prop_map(move |a| {
                    Message::Batch(Batch {
                        job_id: common::dg(j),
                        batch_id: b,
                        kernel: k,
                        models: m.clone(),
                        points: p.clone().into(),
                        actions: a,
                    })
                })
            }),
        (any::<u64>(), any::<Option<u64>>()).prop_map(|(j, b)| Message::Cancel(Cancel {
            job_id: common::dg(j),
            batch_id: b
        })),
        (any::<u64>(), any::<u64>(), array(8, 1..4)).prop_map(|(j, b, v)| Message::Values(Values {
            job_id: common::dg(j),
            batch_id: b,
            busy_nanos: 12345,
            values: v
        })),
        (
            any::<u64>(),
            any::<bool>(),
            prop::collection::vec(any::<u64>(), 0..10)
        )
            .prop_map(|(j, b, m)| {
                Message::Missing(Missing {
                    job_id: common::dg(j),
                    job: b,
                    models: m.into_iter().map(common::dg).collect(),
                })
            }),
        (any::<u64>(), any::<u64>(), any::<u16>(), "[ -~é]{0,60}").prop_map(|(j, b, c, m)| {
            Message::Error(ErrorReply::new(common::dg(j), b, ErrorCode::from_code(c), &m))
        }),
        any::<u64>().prop_map(|id| Message::Ack(Ack { id: common::dg(id) })),
        array(5, 1..6).prop_map(|s| Message::PolicyQuery(PolicyQuery { states: s })),
        array(5, 1..3).prop_map(|a| Message::PolicyReply(PolicyReply { actions: a })),
    ]
}

fn grid() -> impl Strategy<Value = Grid> {
    prop_oneof![
        (-10.0..0.0f64, 0.5..10.0f64, 2..6usize).prop_map(|(lo, w, n)| Grid::uniform(lo, lo + w, n).unwrap()),
        (-10.0..0.0f64, 0.5..10.0f64, 2..6usize)
            .prop_map(|(lo, w, n)| Grid::periodic(lo, lo + w, n).unwrap()),
        (1..5usize).prop_map(|n| Grid::discrete((0..n).map(|k| k as f64 * 1.5).collect()).unwrap()),
    ]
}

fn function() -> impl Strategy<Value = TtFunction> {
    (
        prop::collection::vec((grid(), any::<bool>()), 1..5),
        prop::collection::vec(1..4usize, 4),
    )
        .prop_flat_map(|(g, inner)| {
            let d = g.len();
            let mut ranks = vec![1];
            ranks.extend_from_slice(&inner[..d - 1]);
            ranks.push(1);
            let sizes: Vec<usize> = g.iter().map(|(g, _)| g.len()).collect();
            let total: usize = (0..d).map(|k| ranks[k] * sizes[k] * ranks[k + 1]).sum();
            prop::collection::vec(-5.0..5.0f64, total).prop_map(move |vals| {
                let mut at = 0;
                let cores = (0..d)
                    .map(|k| {
                        let len = ranks[k] * sizes[k] * ranks[k + 1];
                        let c =
                            Core::from_data(ranks[k], sizes[k], ranks[k + 1], vals[at..at + len].to_vec());
                        at += len;
                        c.unwrap()
                    })
                    .collect();
                let grids = g.iter().map(|(g, _)| g.clone()).collect();
                let interp = g
                    .iter()
                    .map(|&(_, c)| if c { Interp::Cubic } else { Interp::Linear })
                    .collect();
                TtFunction::new(TensorTrain::new(cores).unwrap(), grids, interp).unwrap()
            })
        })
}

/// Decodes with every entry point; only returns, never panics. A frame that decodes must
/// re-encode to bytes that decode to the same message.
fn decode_everything(bytes: &[u8]) {
    let loose = Limits {
        allow_non_finite: true,
        ..Limits::default()
    };
    for limits in [Limits::default(), loose] {
        if let Ok(m) = decode_with(bytes, &limits) {
            let again = encode_with(&m, &limits).expect("a decoded message re-encodes");
            let m2 = decode_with(&again, &limits).expect("and decodes again");
            // Compared as canonical bytes, not as messages: under the loose limits a NaN
            // coordinate decodes fine and never equals itself (a random proptest seed
            // found such a frame in CI).
            assert_eq!(encode_with(&m2, &limits).expect("re-encodes again"), again);
        }
        let _ = decode_model_with(bytes, &limits);
        let _ = decode_policy_request(bytes, &limits);
        let _ = decode_policy_json_reply(bytes, &limits);
    }
}

/// `cases` cases from a fixed seed (the same cases on every run, as CI needs), with no
/// failure file (the tests have no `lib.rs` beside them to put one next to).
fn fixed_config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x7712_5eed),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(fixed_config(256))]

    #[test]
    fn valid_messages_round_trip(m in message()) {
        let bytes = encode(&m).unwrap();
        // Every bulk is whole f64s after 8-aligned headers, except opaque model blobs.
        prop_assert!(bytes.len() & 7 == 0 || matches!(m, Message::ModelPut(_)));
        prop_assert_eq!(decode(&bytes).unwrap(), m);
    }

    #[test]
    fn models_round_trip(f in function()) {
        let blob = encode_model(&f).unwrap();
        prop_assert_eq!(&decode_model(&blob).unwrap(), &f);
        prop_assert_eq!(encode_model(&f).unwrap(), blob);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        decode_everything(&bytes);
        // The same bytes behind a valid magic and version, so they reach the headers.
        for magic in [&b"TTPI\x01\x00"[..], &b"TTFN\x01\x00\x01\x00"[..]] {
            let mut b = magic.to_vec();
            b.extend_from_slice(&bytes);
            decode_everything(&b);
        }
    }

    #[test]
    fn mutated_frames_never_panic(
        m in message(),
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut bytes = encode(&m).unwrap();
        for (at, v) in &edits {
            let i = at.index(bytes.len());
            bytes[i] = *v;
        }
        decode_everything(&bytes);
        decode_everything(&bytes[..cut.index(bytes.len() + 1)]);
    }

    #[test]
    fn mutated_models_never_panic(
        f in function(),
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let mut blob = encode_model(&f).unwrap();
        for (at, v) in &edits {
            let i = at.index(blob.len());
            blob[i] = *v;
        }
        decode_everything(&blob);
    }
}
