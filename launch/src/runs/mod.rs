//! One run of a scenario and the files it leaves.
//!
//! Bottom up: the scenario files of `capstep pattern` ([`scenario`]), what a simulated run's
//! ground truth says ([`outcome`]) and the output files' errors ([`output`]); the offline closed
//! loop on the ideal LIPM ([`offline`]), its plots ([`plot`]) and reports ([`report`]), the whole
//! of `capstep pattern` ([`pattern`]); the stack in one process under the lockstep driver
//! ([`simrun`]) and as a process group ([`group`]).

pub mod group;
pub mod offline;
pub mod outcome;
pub mod output;
pub mod pattern;
pub mod plot;
pub mod report;
pub mod scenario;
pub mod simrun;
