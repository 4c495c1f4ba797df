//! Sweeps made of many runs: the push envelope ([`envelope`], its plots [`envelope_plot`]), the
//! debris sweep ([`debris`]) and the kill matrix ([`killmatrix`]).

pub mod debris;
pub mod envelope;
pub mod envelope_plot;
pub mod killmatrix;
