//! `capstep-pattern-gen`: the pattern generator on the bus named by the environment.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("pattern-gen");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_pattern_gen::main_from_args(&args)
}
