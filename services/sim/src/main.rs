//! `capstep-sim`: the simulated robot on the bus named by the environment.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("sim");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_sim::shell::sim_main(&args)
}
