//! `gearbox-worker`: a `ttpi-worker` that also knows the `gearbox` system, for
//! `gearbox-ttpi train gearbox --workers zenoh`.

fn main() -> std::process::ExitCode {
    worker::serve::main_with(vec![ttpi_gearbox::info()])
}
