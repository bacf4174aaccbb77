//! `gearbox-ttpi`: the whole `ttpi` command line (train, eval, act, plot, sweep, serve,
//! worker, ...) with the `gearbox` system added to the built-in ones.

fn main() -> std::process::ExitCode {
    coordinator::app::main_with(vec![ttpi_gearbox::info()])
}
