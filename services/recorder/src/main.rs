//! `capstep-recorder --out FILE.mcap [--meta KEY=VALUE ...]`: records every topic of the bus the
//! launcher named in the environment until SIGINT or SIGTERM, then writes the summary and prints
//! one JSON line per topic with what was recorded and what was missing.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("recorder");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_recorder::main_from_args(&args)
}
