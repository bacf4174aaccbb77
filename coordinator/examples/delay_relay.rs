//! A TCP relay that adds a one-way delay in each direction: latency for testing a
//! cluster where the kernel has no `netem` qdisc (as on CI machines).
//!
//! ```text
//! cargo run --release -p coordinator --example delay_relay -- LISTEN UPSTREAM DELAY_MS
//! # e.g. in a worker's network namespace, then point the worker at the relay:
//! ip netns exec w1 target/release/examples/delay_relay 127.0.0.1:7000 10.213.1.1:7447 2 &
//! ip netns exec w1 ttpi-worker --connect tcp/127.0.0.1:7000
//! ```
//!
//! Each chunk read is written `DELAY_MS` later; chunks keep their order and throughput
//! is not limited. `coordinator/tests/netns.rs` uses the same code in process.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::channel;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Accepts on `l` until `stop` is set; relays each connection to `upstream` with
/// `delay` each way. A connection whose upstream cannot be reached in 2 s is dropped
/// (the client retries).
pub fn serve(l: TcpListener, upstream: SocketAddr, delay: Duration, stop: Arc<AtomicBool>) {
    l.set_nonblocking(true).expect("non-blocking listener");
    while !stop.load(Ordering::Relaxed) {
        match l.accept() {
            Ok((down, _)) => {
                let _ = down.set_nonblocking(false);
                let Ok(up) = TcpStream::connect_timeout(&upstream, Duration::from_secs(2)) else {
                    continue;
                };
                let _ = (down.set_nodelay(true), up.set_nodelay(true));
                match (down.try_clone(), up.try_clone()) {
                    (Ok(d2), Ok(u2)) => {
                        pump(d2, u2, delay);
                        pump(up, down, delay);
                    }
                    _ => continue,
                }
            }
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Copies `from` to `to` on two threads, each chunk `delay` after it was read.
pub fn pump(mut from: TcpStream, mut to: TcpStream, delay: Duration) {
    let (tx, rx) = channel::<(Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 1 << 16];
        while let Ok(n) = from.read(&mut buf) {
            if n == 0 || tx.send((Instant::now() + delay, buf[..n].to_vec())).is_err() {
                break;
            }
        }
    });
    std::thread::spawn(move || {
        for (at, chunk) in rx {
            let now = Instant::now();
            if at > now {
                std::thread::sleep(at - now);
            }
            if to.write_all(&chunk).is_err() {
                break;
            }
        }
        let _ = to.shutdown(std::net::Shutdown::Both);
    });
}

#[allow(dead_code)] // the test includes this file as a module
fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: delay_relay LISTEN_ADDR UPSTREAM_ADDR DELAY_MS";
    let [listen, upstream, delay] = &args[..] else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let parsed = (
        listen.parse::<SocketAddr>(),
        upstream.parse::<SocketAddr>(),
        delay
            .parse::<f64>()
            .ok()
            .filter(|d| d.is_finite() && (0.0..=10_000.0).contains(d)),
    );
    let (Ok(listen), Ok(upstream), Some(delay)) = parsed else {
        eprintln!("delay_relay: bad arguments ({usage}; DELAY_MS in 0..=10000)");
        std::process::exit(2);
    };
    let l = TcpListener::bind(listen).unwrap_or_else(|e| {
        eprintln!("delay_relay: cannot listen on {listen}: {e}");
        std::process::exit(1);
    });
    serve(
        l,
        upstream,
        Duration::from_secs_f64(delay / 1000.0),
        Arc::new(AtomicBool::new(false)),
    );
}
