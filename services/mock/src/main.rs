//! `capstep-mock --service NAME [--ticks N]`: a mock node on the bus named by the environment.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("mock");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_mock::main_from_args(&args)
}
