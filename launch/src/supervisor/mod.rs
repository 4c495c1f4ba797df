//! Process groups: the launcher that starts, supervises and stops them ([`launcher`]), and the
//! emulated CPU contention a launch can run under ([`contention`]).

pub mod contention;
pub mod launcher;
