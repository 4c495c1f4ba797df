//! Warnings and errors reach the bus's `log` topic (and so the recorder's MCAP log), lower levels
//! only stderr; the records are bounded and cut to fit.

use capstep_bus::{Bus, BusConfig, BusFilesGuard, diagnostics};
use capstep_msg::topics;

#[test]
fn warnings_and_errors_are_published_on_the_log_topic_and_infos_are_not() {
    diagnostics::init("diag-test");
    let config = BusConfig::isolated("diagnostics");
    let _files = BusFilesGuard::new(&config);
    let bus = Bus::open(&config, "diag").expect("bus");
    let mut publisher = bus.publisher(&topics::LOG).expect("publisher");
    let mut sub = bus.subscriber(&topics::LOG).expect("subscriber");
    tracing::info!("only on stderr");
    tracing::warn!(tick = 7, "drive {} is slow", "l_knee");
    tracing::error!("{}", "é".repeat(200));
    diagnostics::publish_pending(&mut publisher, 42).expect("publish");
    let got: Vec<_> = std::iter::from_fn(|| sub.receive().expect("receive")).collect();
    assert_eq!(got.len(), 2, "{got:?}");
    assert_eq!(got[0].level, 4);
    assert_eq!(got[0].node(), "diag-test");
    assert_eq!(got[0].text(), "drive l_knee is slow tick=7");
    assert_eq!(got[0].header.tick, 42);
    assert_eq!(got[1].level, 5);
    // 200 two-byte characters do not fit in 256 bytes: cut at a character boundary.
    assert_eq!(got[1].text(), "é".repeat(128));
    assert_eq!(diagnostics::dropped(), 0);
}
