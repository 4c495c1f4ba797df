//! `capstep-servo`: the servo on the bus named by the environment.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("servo");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_servo::main_from_args(&args)
}
