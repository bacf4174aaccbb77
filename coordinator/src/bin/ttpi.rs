//! `ttpi`: train, evaluate, inspect, plot, benchmark and use TTPI policies
//! ([`coordinator::app`], with the built-in systems only).

fn main() -> std::process::ExitCode {
    coordinator::app::main_with(Vec::new())
}
