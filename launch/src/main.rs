//! `capstep`: the project's command; see [`capstep_launch::cli`].

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    capstep_launch::cli::main_from_args(&args)
}
