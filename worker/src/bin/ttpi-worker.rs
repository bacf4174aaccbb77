//! `ttpi-worker`: evaluates ttpi kernels for a coordinator over zenoh
//! ([`worker::serve::main_with`], with the built-in systems only).
//!
//! `ttpi-worker --connect tcp/HOST:7447 [--threads N] [--config zenoh.json5] [--id NAME]`

fn main() -> std::process::ExitCode {
    worker::serve::main_with(Vec::new())
}
