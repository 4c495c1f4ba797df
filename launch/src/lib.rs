//! The `capstep` command's library, laid out by role. Each layer uses only the layers below it
//! (`tests/tests/layering.rs` checks that no module imports one above it):
//!
//! - [`cli`]: the command line, on top of everything below.
//! - [`experiments`]: the sweeps made of many runs ([`experiments::envelope`],
//!   [`experiments::killmatrix`]).
//! - [`runs`]: one run of a scenario: on the ideal LIPM ([`runs::offline`], `capstep pattern`), in
//!   one process under the lockstep driver ([`runs::simrun`]) or as a process group
//!   ([`runs::group`]), and the files it leaves (summaries, CSV, plots).
//! - [`teleop`]: driving a running group from the terminal.
//! - [`supervisor`]: the launcher of process groups and the emulated CPU contention.
//! - [`registry`]: the one table of capstep's nodes.
//! - [`replay`]: a node re-run on a log, compared bit for bit.
//! - [`results`]: the results pages a measuring command writes into `docs/results/`.

pub mod cli;
pub mod experiments;
pub mod registry;
pub mod replay;
pub mod results;
pub mod runs;
pub mod supervisor;
pub mod teleop;
