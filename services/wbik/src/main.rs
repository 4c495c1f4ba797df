//! `capstep-wbik`: the whole-body IK on the bus named by the environment.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("wbik");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_wbik::main_from_args(&args)
}
