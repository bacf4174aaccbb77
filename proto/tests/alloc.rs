//! Hostile lengths must be refused before anything of that size is allocated. A counting
//! global allocator records the largest single allocation while each input is decoded.
//! One test function only, so no other test thread allocates meanwhile.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use common::*;
use proto::*;

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Largest allocation made by `f`.
fn largest_during(f: impl FnOnce()) -> usize {
    LARGEST.store(0, Ordering::Relaxed);
    f();
    LARGEST.load(Ordering::Relaxed)
}

#[test]
fn lying_lengths_allocate_nothing_large() {
    let loose = Limits {
        max_points: usize::MAX,
        max_dim: usize::MAX,
        max_items: usize::MAX,
        max_string: usize::MAX,
        ..Limits::default()
    };
    let model_header = {
        // grids: list of 2^40 entries, nothing after.
        let h = u64s(&[1 << 40]);
        let mut b = b"TTFN".to_vec();
        b.extend_from_slice(&1u16.to_le_bytes());
        b.extend_from_slice(&[1, 0]);
        b.extend_from_slice(&(h.len() as u32).to_le_bytes());
        b.extend_from_slice(&h);
        b
    };
    let inputs: Vec<(&str, Vec<u8>)> = vec![
        (
            "string of 2^62 bytes",
            raw_frame(2, &[vec![9; 32], u64s(&[1 << 62])].concat(), &[]),
        ),
        (
            "string of 2^19 bytes",
            raw_frame(2, &[vec![9; 32], u64s(&[1 << 19])].concat(), &[]),
        ),
        (
            "params list of 2^60",
            raw_frame(
                2,
                &[vec![9; 32], u64s(&[1]), b"s".to_vec(), u64s(&[1 << 60])].concat(),
                &[],
            ),
        ),
        (
            "missing list of 2^40",
            raw_frame(7, &[vec![9; 32], vec![0], u64s(&[1 << 40])].concat(), &[]),
        ),
        (
            "batch of 2^40 points",
            raw_frame(
                4,
                &[
                    vec![1; 32],
                    u64s(&[2]),
                    vec![1],
                    u64s(&[0, 1 << 40]),
                    vec![1, 0, 0, 0, 0, 0, 0, 0],
                ]
                .concat(),
                &[0; 64],
            ),
        ),
        (
            "values 2^33 x 2^31",
            raw_frame(
                6,
                &[
                    vec![1; 32],
                    u64s(&[2, 1 << 33]),
                    (1u32 << 31).to_le_bytes().to_vec(),
                ]
                .concat(),
                &[0; 64],
            ),
        ),
        (
            "model put of 2^50 bytes",
            raw_frame(3, &[vec![0; 32], u64s(&[1 << 50])].concat(), &[0; 16]),
        ),
        (
            "model put of 2^25 bytes",
            raw_frame(3, &[vec![0; 32], u64s(&[1 << 25])].concat(), &[0; 16]),
        ),
        ("model blob with 2^40 grids", model_header),
    ];
    for (what, bytes) in &inputs {
        for limits in [Limits::default(), loose.clone()] {
            let mut result = None;
            let largest = largest_during(|| {
                result = Some(if bytes.starts_with(b"TTFN") {
                    decode_model_with(bytes, &limits).map(|_| ())
                } else {
                    decode_with(bytes, &limits).map(|_| ())
                });
            });
            let err = result.unwrap().expect_err(what);
            // Headers here are under 64 bytes: bincode's claim limit is then 1 KiB.
            assert!(largest <= 1024, "{what}: allocated {largest} bytes ({err})");
        }
    }
    // A real 1 MB batch allocates what it holds, as a sanity check of the counter.
    let big = Message::Values(Values {
        job_id: Digest([1; 32]),
        batch_id: 1,
        busy_nanos: 12345,
        values: arr(1 << 17, 1, 0.0),
    });
    let bytes = encode(&big).unwrap();
    assert!(largest_during(|| drop(decode(&bytes).unwrap())) >= 8 << 17);
}
