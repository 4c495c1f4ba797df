//! Sweeps made of many runs: the push envelope ([`envelope`], its plots [`envelope_plot`]) and
//! the kill matrix ([`killmatrix`]).

pub mod envelope;
pub mod envelope_plot;
pub mod killmatrix;
