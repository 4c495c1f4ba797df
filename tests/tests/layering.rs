//! The crates below the algorithms (messages, bus, CAN, node model, record, robot model,
//! configuration) never depend on the algorithm crate, `capstep-common`: they read the
//! configuration crate instead.

#[test]
fn the_lower_crates_do_not_import_the_algorithm_crate() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for krate in ["msg", "bus", "can", "node", "record", "robot", "config"] {
        let manifest = root.join("common").join(krate).join("Cargo.toml");
        let text = std::fs::read_to_string(&manifest).expect("manifest");
        let deps: Vec<&str> = text.lines().filter(|l| l.starts_with("capstep-")).collect();
        assert!(
            !deps.iter().any(|l| l.starts_with("capstep-common")),
            "common/{krate} depends on the algorithm crate: {deps:?}"
        );
    }
}
