//! Round trips of every message and of model blobs; refusal of truncated, foreign,
//! oversized and inconsistent inputs.

mod common;

use common::*;
use proto::*;

#[test]
fn every_message_round_trips() {
    for m in samples() {
        let bytes = encode(&m).unwrap();
        assert_eq!(&bytes[..4], b"TTPI");
        assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), PROTOCOL_VERSION);
        // Bulk starts 8-aligned: header end rounded up.
        let h = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
        let bulk_start = (12 + h).div_ceil(8) * 8;
        assert!(bytes.len() >= bulk_start, "{}", codec::kind_name(&m));
        assert_eq!(decode(&bytes).unwrap(), m, "{}", codec::kind_name(&m));
    }
}

#[test]
fn error_reply_is_one_line_and_bounded() {
    let e = ErrorReply::new(dg(1), 2, ErrorCode::Internal, &"é\n".repeat(5000));
    assert!(!e.message.contains('\n'));
    assert!(e.message.len() <= Limits::default().max_string);
    assert_eq!(
        decode(&encode(&Message::Error(e.clone())).unwrap()).unwrap(),
        Message::Error(e)
    );
    // A hand-made error with a newline is refused both ways.
    let bad = Message::Error(ErrorReply {
        job_id: Digest::NONE,
        batch_id: 0,
        code: ErrorCode::Internal,
        message: "two\nlines".into(),
    });
    assert!(matches!(encode(&bad), Err(ProtoError::Inconsistent(_))));
}

#[test]
fn batch_bulk_is_raw_little_endian() {
    let m = &samples()[3];
    let Message::Batch(b) = m else {
        panic!("sample 3 is a batch")
    };
    let (Columns::Coords(p), Some(Columns::Coords(a))) = (&b.points, &b.actions) else {
        panic!("sample 3 has coordinates")
    };
    let bytes = encode(m).unwrap();
    let n = p.data().len() + a.data().len();
    let bulk = &bytes[bytes.len() - 8 * n..];
    assert_eq!(bulk[..8], p.data()[0].to_le_bytes());
    let last = a.data().last().unwrap();
    assert_eq!(bulk[8 * n - 8..], last.to_le_bytes());
}

#[test]
fn node_indices_are_bit_packed_and_padded_to_8() {
    let m = samples()
        .into_iter()
        .find(|m| matches!(m, Message::Batch(b) if matches!(b.points, Columns::Nodes(_))))
        .expect("a node-encoded sample");
    let Message::Batch(b) = &m else { unreachable!() };
    let (Columns::Nodes(p), Some(Columns::Coords(a))) = (&b.points, &b.actions) else {
        panic!("nodes then coordinates")
    };
    let bytes = encode(&m).unwrap();
    // Columns of max 65535, 7 and 300: 16, 3 and 9 bits, 28 a row; 3 rows = 84 bits = 11
    // bytes, 5 of padding, then the 6 f64 actions.
    let hlen = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    let header = &bytes[12..12 + hlen];
    // point_bits: u64 count 3, then 16, 3, 9; action_bits: count 0.
    let tail = [
        3u64.to_le_bytes().to_vec(),
        vec![16, 3, 9],
        0u64.to_le_bytes().to_vec(),
    ]
    .concat();
    assert!(header.ends_with(&tail), "{header:?}");
    let bulk = &bytes[bytes.len() - 16 - 8 * a.data().len()..];
    let mut want = [0u8; 16];
    let mut at = 0;
    for row in p.data().chunks(3) {
        for (&x, w) in row.iter().zip([16, 3, 9]) {
            for k in 0..w {
                if x >> k & 1 == 1 {
                    want[at / 8] |= 1 << (at % 8);
                }
                at += 1;
            }
        }
    }
    assert_eq!(&bulk[..16], &want[..]);
    assert_eq!(bulk[16..24], a.data()[0].to_le_bytes());
    // Non-zero padding, a width of 17 or 0, and a width count off the column count are
    // refused.
    let pad_at = bytes.len() - 8 * a.data().len() - 1;
    let mut bad = bytes.clone();
    bad[pad_at] = 1;
    assert!(matches!(decode(&bad), Err(ProtoError::Malformed(_))), "padding");
    let mut bad = bytes.clone();
    bad[pad_at - 5] |= 0x80; // the last bit of byte 11 (bits 84..88 are padding)
    assert!(
        matches!(decode(&bad), Err(ProtoError::Malformed(_))),
        "padding bits"
    );
    for w in [17u8, 0] {
        let mut bad = bytes.clone();
        bad[12 + hlen - 9] = w; // the third width
        assert!(decode(&bad).is_err(), "width {w}");
    }
    // A 2-node column costs one bit a point.
    let mut small_b = b.clone();
    small_b.points = Columns::Nodes(NodeArray::new(3, 3, vec![0, 1, 1, 1, 0, 1, 0, 0, 1]).unwrap());
    let small_m = Message::Batch(small_b);
    let sb = encode(&small_m).unwrap();
    assert_eq!(decode(&sb).unwrap(), small_m);
    assert_eq!(
        sb.len() + 8,
        bytes.len(),
        "9 bits take one padded 8-byte word, 84 bits two"
    );
    // Nodes resolve through the grids, and an index past a grid's end is an error.
    let g = tt::Grid::uniform(0.0, 1.0, 65536).unwrap();
    let grids = vec![g.clone(), g.clone(), g];
    let xs = b.points.coords("points", &grids).unwrap();
    assert_eq!(xs[3], 1.0);
    assert_eq!(xs[8], 300.0 / 65535.0);
    let small = vec![tt::Grid::uniform(0.0, 1.0, 300).unwrap(); 3];
    let e = b.points.coords("points", &small).unwrap_err().to_string();
    assert!(e.contains("row 1, column 0"), "{e}");
}

#[test]
fn truncated_at_every_offset_is_an_error() {
    for m in samples() {
        let bytes = encode(&m).unwrap();
        for cut in 0..bytes.len() {
            assert!(
                decode(&bytes[..cut]).is_err(),
                "{} cut at {cut}",
                codec::kind_name(&m)
            );
        }
        // And one byte too many.
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(decode(&long), Err(ProtoError::Malformed(_))));
    }
    let blob = encode_model(&sample_function()).unwrap();
    for cut in 0..blob.len() {
        assert!(decode_model(&blob[..cut]).is_err(), "model cut at {cut}");
    }
}

#[test]
fn wrong_magic_and_version_are_named() {
    let bytes = encode(&samples()[0]).unwrap();
    let mut v = bytes.clone();
    // A version-1 peer (FNV-1a 64 ids) is refused with both versions named.
    v[4] = 1;
    assert_eq!(
        decode(&v),
        Err(ProtoError::Version {
            found: 1,
            expected: 3
        })
    );
    let msg = decode(&v).unwrap_err().to_string();
    assert!(msg.contains("version 1") && msg.contains("version 3"), "{msg}");
    let mut m = bytes.clone();
    m[0] = b'X';
    assert!(matches!(decode(&m), Err(ProtoError::BadMagic { .. })));
    let mut f = bytes.clone();
    f[7] = 1;
    assert!(matches!(decode(&f), Err(ProtoError::Malformed(_))));
    let mut k = bytes;
    k[6] = 200;
    assert!(matches!(decode(&k), Err(ProtoError::Malformed(_))));

    let blob = encode_model(&sample_function()).unwrap();
    let mut bv = blob.clone();
    bv[4] = 9;
    assert_eq!(
        decode_model(&bv),
        Err(ProtoError::Version {
            found: 9,
            expected: 1
        })
    );
    // A frame is not a model blob and vice versa.
    assert!(matches!(
        decode_model(&encode(&samples()[0]).unwrap()),
        Err(ProtoError::BadMagic { .. })
    ));
    assert!(matches!(decode(&blob), Err(ProtoError::BadMagic { .. })));
}

#[test]
fn model_blob_round_trips_and_evaluates_the_same() {
    let f = sample_function();
    let blob = encode_model(&f).unwrap();
    let g = decode_model(&blob).unwrap();
    assert_eq!(g, f);
    for x in [[0.3, 1.0, 1.0], [-1.0, 6.0, 3.5], [2.0, 0.1, 0.0]] {
        assert_eq!(g.eval(&x).unwrap().to_bits(), f.eval(&x).unwrap().to_bits());
    }
    // Canonical: same function, same bytes, same hash; a changed value changes the hash.
    assert_eq!(encode_model(&g).unwrap(), blob);
    assert_eq!(model_hash(&f).unwrap(), ModelHash::of(&blob));
    let mut h = f.clone();
    let mut cores = h.tt.cores().to_vec();
    cores[1].data[0] += 1e-12;
    h.tt = tt::TensorTrain::new(cores).unwrap();
    assert_ne!(model_hash(&h).unwrap(), model_hash(&f).unwrap());
    // Size: prefix + header + padding + 8 bytes per parameter (4*2 + 2*5*3 + 3*3 = 47).
    assert!(
        blob.len() >= 12 + 47 * 8 && blob.len() < 12 + 47 * 8 + 200,
        "{}",
        blob.len()
    );
}

#[test]
fn model_put_hash_is_checked() {
    let Message::ModelPut(mut m) = samples()[2].clone() else {
        panic!("sample 2 is a model put")
    };
    m.hash.0[31] ^= 1;
    // The encoder trusts the hash (ModelPut::new computed it); the decoder refuses it.
    let bytes = encode(&Message::ModelPut(m.clone())).unwrap();
    assert!(matches!(decode(&bytes), Err(ProtoError::Inconsistent(_))));
    assert!(matches!(
        Message::ModelPut(m.clone()).validate(&proto::Limits::default()),
        Err(ProtoError::Inconsistent(_))
    ));
    // Hand-made frame with a wrong hash: refused on decoding too.
    let mut header = [m.hash.0.to_vec(), u64s(&[m.blob.len() as u64])].concat();
    let bytes = raw_frame(3, &header, &m.blob);
    assert!(matches!(decode(&bytes), Err(ProtoError::Inconsistent(_))));
    header = [ModelHash::of(&m.blob).0.to_vec(), u64s(&[m.blob.len() as u64])].concat();
    assert!(decode(&raw_frame(3, &header, &m.blob)).is_ok());
}

#[test]
fn corrupted_model_blobs_are_refused() {
    let blob = encode_model(&sample_function()).unwrap();
    let h = u32::from_le_bytes(blob[8..12].try_into().unwrap()) as usize;
    let data_start = (12 + h).div_ceil(8) * 8;
    // A NaN in a core.
    let mut nan = blob.clone();
    nan[data_start..data_start + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(matches!(decode_model(&nan), Err(ProtoError::Inconsistent(_))));
    let lenient = Limits {
        allow_non_finite: true,
        ..Limits::default()
    };
    assert!(decode_model_with(&nan, &lenient).unwrap().tt.cores()[0].data[0].is_nan());
    // Non-zero padding.
    if data_start > 12 + h {
        let mut p = blob.clone();
        p[12 + h] = 1;
        assert!(matches!(decode_model(&p), Err(ProtoError::Malformed(_))));
    }
    // The last shape's r1 (last 4 header bytes) changed from 1 to 2: more values claimed
    // than follow, and ranks would not end in 1.
    let mut s = blob.clone();
    s[12 + h - 4] = 2;
    assert!(matches!(decode_model(&s), Err(ProtoError::Truncated { .. })));
    // Dimension above the limit.
    let tight = Limits {
        max_dim: 2,
        ..Limits::default()
    };
    assert!(matches!(
        decode_model_with(&blob, &tight),
        Err(ProtoError::TooLarge { .. })
    ));
    assert!(matches!(
        encode_model_with(&sample_function(), &tight),
        Err(ProtoError::TooLarge { .. })
    ));
}

#[test]
fn inconsistent_batches_are_refused() {
    let Message::Batch(b) = samples()[3].clone() else {
        panic!("sample 3 is a batch")
    };
    // Actions for a different number of points.
    let mut c = b.clone();
    c.actions = Some(arr(4, 2, 0.0).into());
    assert!(matches!(
        encode(&Message::Batch(c)),
        Err(ProtoError::Inconsistent(_))
    ));
    // Two models with one role.
    let mut c = b.clone();
    c.models.push(c.models[0]);
    assert!(matches!(
        encode(&Message::Batch(c)),
        Err(ProtoError::Inconsistent(_))
    ));
    // NaN in points: refused by default, allowed when asked.
    let mut c = b.clone();
    let Columns::Coords(p) = &c.points else {
        panic!("coordinates")
    };
    let mut d = p.data().to_vec();
    d[4] = f64::INFINITY;
    c.points = Array2::new(5, 3, d).unwrap().into();
    let m = Message::Batch(c);
    assert!(matches!(encode(&m), Err(ProtoError::Inconsistent(_))));
    let lenient = Limits {
        allow_non_finite: true,
        ..Limits::default()
    };
    let bytes = encode_with(&m, &lenient).unwrap();
    assert!(matches!(decode(&bytes), Err(ProtoError::Inconsistent(_))));
    assert_eq!(decode_with(&bytes, &lenient).unwrap(), m);
    // Shape vs buffer.
    assert!(Array2::new(2, 3, vec![0.0; 5]).is_err());
    assert!(Array2::new(2, 0, vec![]).is_err());
    assert!(Array2::new(usize::MAX, 2, vec![]).is_err());
    // Hand-made: 5 points of dim 3 declared, 4 points of data, no actions.
    let header = [
        job_and_batch(),
        vec![1],
        u64s(&[0, 5]),
        3u32.to_le_bytes().to_vec(),
        vec![0; 4],
        vec![0; 16], // two empty bit-width lists: f64 points, no actions
    ]
    .concat();
    let bulk = vec![0u8; 8 * 12];
    assert!(matches!(
        decode(&raw_frame(4, &header, &bulk)),
        Err(ProtoError::Truncated { .. })
    ));
    let bulk = vec![0u8; 8 * 15];
    assert!(decode(&raw_frame(4, &header, &bulk)).is_ok());
    // Dimension 0 declared.
    let header = [job_and_batch(), vec![1], u64s(&[0, 5]), vec![0; 24]].concat();
    assert!(matches!(
        decode(&raw_frame(4, &header, &[])),
        Err(ProtoError::Inconsistent(_))
    ));
    // Unknown kernel and role codes.
    let header = [
        job_and_batch(),
        vec![9],
        u64s(&[0, 1]),
        1u32.to_le_bytes().to_vec(),
        vec![0; 4],
        vec![0; 16], // two empty bit-width lists: f64 points, no actions
    ]
    .concat();
    assert!(matches!(
        decode(&raw_frame(4, &header, &[0; 8])),
        Err(ProtoError::Malformed(_))
    ));
    let header = [
        job_and_batch(),
        vec![1],
        u64s(&[1]),
        vec![7],
        vec![5; 32],
        u64s(&[1]),
        1u32.to_le_bytes().to_vec(),
        vec![0; 4],
        vec![0; 16], // two empty bit-width lists: f64 points, no actions
    ]
    .concat();
    assert!(matches!(
        decode(&raw_frame(4, &header, &[0; 8])),
        Err(ProtoError::Malformed(_))
    ));
}

/// A batch header's first fields: a job id, then batch id 2.
fn job_and_batch() -> Vec<u8> {
    [vec![1; 32], u64s(&[2])].concat()
}

/// A `JobPut` header whose job id is the content id of `system` and `params` (taken in
/// the order given, as a hostile peer may send them).
fn job_header(system: &str, params: &[(&str, &str)]) -> Vec<u8> {
    let map = params
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    job_header_with_id(JobSpec::content_id(system, &map), system, params)
}

fn job_header_with_id(id: Digest, system: &str, params: &[(&str, &str)]) -> Vec<u8> {
    let mut h = id.0.to_vec();
    h.extend(u64s(&[system.len() as u64]));
    h.extend_from_slice(system.as_bytes());
    h.extend(u64s(&[params.len() as u64]));
    for (k, v) in params {
        h.extend(u64s(&[k.len() as u64]));
        h.extend_from_slice(k.as_bytes());
        h.extend(u64s(&[v.len() as u64]));
        h.extend_from_slice(v.as_bytes());
    }
    h.extend(u64s(&[0]));
    h
}

#[test]
fn job_fields_are_validated() {
    assert!(decode(&raw_frame(2, &job_header("sys", &[("a", "1"), ("b", "2")]), &[])).is_ok());
    // Unsorted and duplicate keys: the encoding is canonical, so both are refused.
    for params in [[("b", "1"), ("a", "2")], [("a", "1"), ("a", "2")]] {
        let f = raw_frame(2, &job_header("sys", &params), &[]);
        assert!(
            matches!(decode(&f), Err(ProtoError::Inconsistent(_))),
            "{params:?}"
        );
    }
    assert!(matches!(
        decode(&raw_frame(2, &job_header("a/b", &[]), &[])),
        Err(ProtoError::InvalidId(_))
    ));
    let f = raw_frame(2, &job_header("s", &[("k=1", "v")]), &[]);
    assert!(matches!(decode(&f), Err(ProtoError::Inconsistent(_))));
    let long = "v".repeat(5000);
    let f = raw_frame(2, &job_header("s", &[("k", &long)]), &[]);
    assert!(matches!(decode(&f), Err(ProtoError::TooLarge { .. })));
    // A job id that is not the content's: refused (a peer cannot put another spec
    // under a job id that a coordinator uses).
    let other = JobSpec::content_id("sys", &Default::default());
    let f = raw_frame(2, &job_header_with_id(other, "sys", &[("actuators", "4")]), &[]);
    match decode(&f) {
        Err(ProtoError::Inconsistent(m)) => assert!(m.contains("does not match its content"), "{m}"),
        r => panic!("a job with a foreign id decoded: {r:?}"),
    }
    let spec = JobSpec::new("sys", [("actuators".to_string(), "4".to_string())].into(), vec![]);
    let mut forged = spec.clone();
    forged.params.insert("actuators".into(), "3".into());
    assert!(matches!(
        encode(&Message::JobPut(forged)),
        Err(ProtoError::Inconsistent(_))
    ));
    assert_eq!(
        decode(&encode(&Message::JobPut(spec.clone())).unwrap()).unwrap(),
        Message::JobPut(spec)
    );
    // Invalid UTF-8 in the system name.
    let mut h = job_header("sys", &[]);
    h[40] = 0xff;
    assert!(matches!(
        decode(&raw_frame(2, &h, &[])),
        Err(ProtoError::Malformed(_))
    ));
    // Hello with a bad worker id.
    let hello = Message::Hello(WorkerHello {
        worker_id: "w*".into(),
        protocol: 1,
        threads: 1,
        in_flight: 0,
        capacity: 1,
    });
    assert!(matches!(encode(&hello), Err(ProtoError::InvalidId(_))));
}

#[test]
fn oversized_declared_lengths_are_refused() {
    // Header length over the limit, with no header bytes present.
    let mut f = raw_frame(9, &[], &[]);
    f[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(decode(&f), Err(ProtoError::TooLarge { .. })));
    // Header length within the limit but more than present.
    f[8..12].copy_from_slice(&1000u32.to_le_bytes());
    assert!(matches!(decode(&f), Err(ProtoError::Truncated { .. })));
    // A string claiming 2^62 bytes.
    let h = [vec![9; 32], u64s(&[1 << 62])].concat();
    assert!(decode(&raw_frame(2, &h, &[])).is_err());
    // A list of params claiming 2^60 entries.
    let h = [vec![9; 32], u64s(&[1]), b"s".to_vec(), u64s(&[1 << 60])].concat();
    assert!(matches!(
        decode(&raw_frame(2, &h, &[])),
        Err(ProtoError::Malformed(_))
    ));
    // A batch of 2^40 points: over max_points; with max_points lifted, over the bytes.
    let h = [
        job_and_batch(),
        vec![1],
        u64s(&[0, 1 << 40]),
        1u32.to_le_bytes().to_vec(),
        vec![0; 4],
        vec![0; 16], // two empty bit-width lists: f64 points, no actions
    ]
    .concat();
    let f = raw_frame(4, &h, &[0; 64]);
    assert!(matches!(decode(&f), Err(ProtoError::TooLarge { .. })));
    let loose = Limits {
        max_points: usize::MAX,
        ..Limits::default()
    };
    assert!(matches!(
        decode_with(&f, &loose),
        Err(ProtoError::Truncated { .. })
    ));
    // Points x dim overflowing u64.
    let h = [
        job_and_batch(),
        vec![1],
        u64s(&[0, u64::MAX]),
        u32::MAX.to_le_bytes().to_vec(),
        vec![0; 4],
        vec![0; 16],
    ]
    .concat();
    let looser = Limits {
        max_points: usize::MAX,
        max_dim: usize::MAX,
        ..Limits::default()
    };
    assert!(matches!(
        decode_with(&raw_frame(4, &h, &[]), &looser),
        Err(ProtoError::Truncated { .. })
    ));
    // The same as bit-packed node indices (one 1-bit column): refused before any
    // allocation, however loose the point limits.
    let mut hn = h[..h.len() - 24].to_vec();
    hn.extend(1u32.to_le_bytes());
    hn.extend(0u32.to_le_bytes());
    hn.extend(1u64.to_le_bytes());
    hn.push(1);
    hn.extend(0u64.to_le_bytes());
    assert!(matches!(
        decode_with(&raw_frame(4, &hn, &[]), &looser),
        Err(ProtoError::TooLarge { .. })
    ));
    // A model blob of 2^50 bytes declared.
    let h = [vec![0; 32], u64s(&[1 << 50])].concat();
    assert!(matches!(
        decode(&raw_frame(3, &h, &[0; 16])),
        Err(ProtoError::TooLarge { .. })
    ));
    // The whole payload over the limit.
    let small = Limits {
        max_payload: 100,
        ..Limits::default()
    };
    let big = encode(&samples()[3]).unwrap();
    assert!(big.len() > 100);
    assert!(matches!(
        decode_with(&big, &small),
        Err(ProtoError::TooLarge { .. })
    ));
    assert!(matches!(
        encode_with(&samples()[3], &small),
        Err(ProtoError::TooLarge { .. })
    ));
    // Too many missing models.
    let many = Message::Missing(Missing {
        job_id: dg(1),
        job: false,
        models: (0..300).map(dg).collect(),
    });
    assert!(matches!(encode(&many), Err(ProtoError::TooLarge { .. })));
}

#[test]
fn policy_json_and_binary_forms() {
    let q = encode_policy_json_query(&[0.5, -1.0, 2.0]).unwrap();
    assert_eq!(std::str::from_utf8(&q).unwrap(), r#"{"state":[0.5,-1.0,2.0]}"#);
    let lim = Limits::default();
    assert_eq!(
        decode_policy_request(&q, &lim).unwrap(),
        PolicyRequest::Json(vec![0.5, -1.0, 2.0])
    );
    assert_eq!(
        decode_policy_request(br#"  {"state": [1, 2], "id": "x"}"#, &lim).unwrap(),
        PolicyRequest::Json(vec![1.0, 2.0])
    );
    let r = encode_policy_json_reply(&[3.0]).unwrap();
    assert_eq!(decode_policy_json_reply(&r, &lim).unwrap(), vec![3.0]);
    let e = encode_policy_json_error("no such policy");
    let err = decode_policy_json_reply(&e, &lim).unwrap_err();
    assert!(err.to_string().contains("no such policy"), "{err}");
    for bad in [
        &b"{"[..],
        br#"{"state": []}"#,
        br#"{"state": "x"}"#,
        br#"{"st": [1]}"#,
        b"[1,2]",
    ] {
        assert!(
            decode_policy_request(bad, &lim).is_err(),
            "{:?}",
            std::str::from_utf8(bad)
        );
    }
    assert!(encode_policy_json_reply(&[f64::NAN]).is_err());
    let too_long = format!("{{\"state\": [{}1]}}", "0,".repeat(300));
    assert!(matches!(
        decode_policy_request(too_long.as_bytes(), &lim),
        Err(ProtoError::TooLarge { .. })
    ));
    // Binary form.
    let states = arr(4, 3, 0.0);
    let bq = encode(&Message::PolicyQuery(PolicyQuery {
        states: states.clone(),
    }))
    .unwrap();
    assert_eq!(
        decode_policy_request(&bq, &lim).unwrap(),
        PolicyRequest::Binary(states)
    );
    let other = encode(&Message::Ack(Ack { id: dg(1) })).unwrap();
    assert!(matches!(
        decode_policy_request(&other, &lim),
        Err(ProtoError::Malformed(_))
    ));
}

#[test]
fn densest_valid_headers_still_decode() {
    // bincode claims size_of::<(String, String)>() = 48 bytes per parameter up front,
    // 2.7x the 18 wire bytes of a 2-byte key and an empty value: the claim limit must
    // leave room for it at every header size.
    for n in [1usize, 10, 40, 100, 256] {
        let params = (0..n).map(|k| (format!("{k:02x}"), String::new())).collect();
        let m = Message::JobPut(JobSpec::new("s", params, vec![]));
        assert_eq!(decode(&encode(&m).unwrap()).unwrap(), m, "{n} params");
    }
    let m = Message::Missing(Missing {
        job_id: dg(1),
        job: false,
        models: (0..256).map(dg).collect(),
    });
    assert_eq!(decode(&encode(&m).unwrap()).unwrap(), m);
}

#[test]
fn json_states_are_read_typed_and_bounded() {
    let lim = Limits::default();
    let read = |s: &str, dim, max| decode_policy_json_states(s.as_bytes(), dim, max, &lim);
    let one = read(r#"{"state": [1, 2.5], "id": {"x": [1, 2, 3]}}"#, 2, 10).unwrap();
    assert_eq!((one.values, one.rows, one.many), (vec![1.0, 2.5], 1, false));
    let many = read(r#" {"states": [[1, 2], [3, 4], [5, 6]]} "#, 2, 3).unwrap();
    assert_eq!(
        (many.values, many.rows, many.many),
        (vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3, true)
    );
    let err = |s: &str, dim, max| read(s, dim, max).unwrap_err().to_string();
    // Each refusal names its problem.
    assert!(err(r#"{"states": [[1, 2], [3, 4], [5, 6]]}"#, 2, 2).contains("more than 2 states"));
    assert!(err(r#"{"states": [[1, 2], [3]]}"#, 2, 9).contains("state 1 has 1 values, 2 expected"));
    assert!(err(r#"{"states": [[1, 2, 3]]}"#, 2, 9).contains("state 0 has more than 2 values"));
    assert!(err(r#"{"state": [1]}"#, 2, 9).contains("the state has 1 values"));
    assert!(err(r#"{"states": []}"#, 2, 9).contains("empty"));
    assert!(err(r#"{"state": [1, 2], "states": [[1, 2]]}"#, 2, 9).contains("one \"state\""));
    assert!(err(r#"{"other": 1}"#, 2, 9).contains("no \"state\""));
    assert!(err(r#"{"state": [1e999, 0]}"#, 2, 9).contains("JSON query"));
    assert!(err(r#"{"state": [1, 2]} x"#, 2, 9).contains("trailing"));
    assert!(err(r#"[1, 2]"#, 2, 9).contains("JSON query"));
    // A huge payload is refused at the state cap, having read only that far: the cap
    // bounds the memory, not the payload (50 MB of one-value states here).
    let huge = format!("{{\"states\":[{}[0]]}}", "[0],".repeat(12_500_000));
    let e = decode_policy_json_states(huge.as_bytes(), 1, 1 << 16, &lim).unwrap_err();
    assert!(e.to_string().contains("more than 65536 states"), "{e}");
    let small = Limits {
        max_payload: 1000,
        ..Limits::default()
    };
    assert!(matches!(
        decode_policy_json_states(huge.as_bytes(), 1, 1 << 16, &small),
        Err(ProtoError::TooLarge { .. })
    ));
    let a = encode_policy_json_actions(&[1.0, 2.0, 3.0, 4.0], 2).unwrap();
    assert_eq!(
        std::str::from_utf8(&a).unwrap(),
        r#"{"actions":[[1.0,2.0],[3.0,4.0]]}"#
    );
    assert!(encode_policy_json_actions(&[1.0, 2.0, 3.0], 2).is_err());
}

#[test]
fn a_model_with_a_descending_discrete_grid_is_refused() {
    let blob = encode_model(&sample_function()).unwrap();
    // The sample's discrete grid [0, 1, 3.5], as it stands in the header.
    let asc: Vec<u8> = [0.0f64, 1.0, 3.5].iter().flat_map(|v| v.to_le_bytes()).collect();
    let at = blob
        .windows(asc.len())
        .position(|w| w == asc)
        .expect("grid values in the header");
    let mut desc = blob.clone();
    let rev: Vec<u8> = [3.5f64, 1.0, 0.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    desc[at..at + rev.len()].copy_from_slice(&rev);
    let e = decode_model(&desc).unwrap_err().to_string();
    assert!(e.contains("strictly ascending"), "{e}");
    assert!(decode_model(&blob).is_ok());
}

#[test]
fn random_node_arrays_round_trip_bit_packed() {
    // A small LCG: shapes and column ranges of every size, indices up to 2^16 - 1.
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let mut next = |m: u64| {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (x >> 33) % m
    };
    let Message::Batch(b) = samples()[3].clone() else {
        panic!("a batch")
    };
    for _ in 0..300 {
        let (rows, cols) = (1 + next(40) as usize, 1 + next(12) as usize);
        let tops: Vec<u64> = (0..cols)
            .map(|_| {
                let bits = 1 + next(16);
                1 + next(1 << bits)
            })
            .collect();
        let idx: Vec<u16> = (0..rows * cols)
            .map(|k| next(tops[k % cols].min(65536)) as u16)
            .collect();
        let mut c = b.clone();
        c.points = Columns::Nodes(NodeArray::new(rows, cols, idx).unwrap());
        c.actions = None;
        let m = Message::Batch(c);
        let bytes = encode(&m).unwrap();
        assert_eq!(bytes.len() % 8, 0);
        assert_eq!(decode(&bytes).unwrap(), m);
    }
}
