//! Sweeps made of many runs: the push envelope ([`envelope`]) and the kill matrix
//! ([`killmatrix`]).

pub mod envelope;
pub mod killmatrix;
