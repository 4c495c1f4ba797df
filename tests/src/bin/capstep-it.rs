//! The `capstep` command built into this package, so that its integration tests can start
//! process groups (Cargo gives a test the path of its own package's binaries only).

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_launch::cli::main_from_args(&args)
}
