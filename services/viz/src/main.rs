//! `capstep-viz [--port P] [--host H] [--max-rate-hz R]`: serves the bus the launcher named in the
//! environment live over the Foxglove WebSocket protocol until SIGINT or SIGTERM, then prints one
//! JSON line per channel with what it forwarded, throttled and missed.

fn main() -> std::process::ExitCode {
    capstep_bus::diagnostics::init("viz");
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_viz::main_from_args(&args)
}
