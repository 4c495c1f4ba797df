//! `capstep-estimator`: the estimator on the bus named by the environment.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("estimator");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_estimator::main_from_args(&args)
}
