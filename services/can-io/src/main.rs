//! `capstep-can-io`: can-io on the bus named by the environment.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("can-io");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_can_io::main_from_args(&args)
}
