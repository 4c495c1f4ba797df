//! What the process-group tests and benchmarks share: the profile of a servo chain.

/// A profile named `name` with the recorder (started first), the real servo, mocks of wbik,
/// estimator and can-io, and a pattern-gen process whose node, arguments and restart policy are
/// the TOML lines `pattern_gen`.
pub fn chain_profile(name: &str, pattern_gen: &str) -> String {
    format!(
        r#"
name = "{name}"
[[process]]
name = "recorder"
node = "recorder"
args = ["--out", "{{out}}/run.mcap"]
restart = "never"
wait_ready = true
stop_order = 9
[[process]]
name = "servo"
node = "servo"
restart = "never"
stop_order = 0
[[process]]
name = "wbik"
node = "mock"
args = ["--service", "wbik"]
restart = "never"
stop_order = 1
[[process]]
name = "pattern-gen"
{pattern_gen}
stop_order = 2
[[process]]
name = "estimator"
node = "mock"
args = ["--service", "estimator"]
restart = "never"
stop_order = 3
[[process]]
name = "can-io"
node = "mock"
args = ["--service", "can-io"]
restart = "never"
stop_order = 4
"#
    )
}
