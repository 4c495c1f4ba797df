//! A short run of every fuzz target (the long runs are `capstep-fuzz TARGET --inputs N`): no
//! input panics, and the generator is repeatable.

#[test]
fn every_target_survives_a_short_run() {
    for t in capstep_fuzz::TARGETS {
        // A replay costs a millisecond an input in a debug build.
        let n = if t.name == "replay" { 300 } else { 2000 };
        let r = capstep_fuzz::fuzz(t, n, 7);
        assert_eq!(r.inputs, n);
        assert_eq!(r.crashes, 0, "{}: {:?}", t.name, r.first_crash);
    }
}

#[test]
fn mutations_are_repeatable_and_bounded() {
    let seeds = vec![b"walking = 1".to_vec(), vec![0u8; 40]];
    let run = |seed| {
        let mut rng = capstep_fuzz::Rng::new(seed);
        (0..500)
            .map(|_| capstep_fuzz::mutate(&mut rng, &seeds))
            .collect::<Vec<_>>()
    };
    let a = run(3);
    assert_eq!(a, run(3));
    assert_ne!(a, run(4));
    assert!(a.iter().all(|v| v.len() <= 1 << 16));
    assert!(a.iter().any(|v| !seeds.contains(v)), "it mutates");
}

#[test]
fn a_panicking_input_is_counted_and_kept() {
    let t = capstep_fuzz::Target {
        name: "panics-on-x",
        about: "test",
        seeds: || vec![b"abc".to_vec()],
        run: |input| assert!(!input.contains(&b'x'), "found an x"),
    };
    let r = capstep_fuzz::fuzz(&t, 3000, 1);
    assert!(r.crashes > 0);
    let (input, msg) = r.first_crash.expect("kept");
    assert!(input.contains(&b'x') && msg.contains("found an x"), "{msg}");
}

#[test]
fn jobs_share_the_inputs_as_runs_from_successive_seeds() {
    let t = capstep_fuzz::Target {
        name: "panics-on-x",
        about: "test",
        seeds: || vec![b"abc".to_vec()],
        run: |input| assert!(!input.contains(&b'x'), "found an x"),
    };
    let r = capstep_fuzz::fuzz_jobs(&t, 3001, 5, 3);
    let alone: Vec<_> = [(1001, 5), (1000, 6), (1000, 7)]
        .iter()
        .map(|&(n, seed)| capstep_fuzz::fuzz(&t, n, seed))
        .collect();
    assert_eq!(r.inputs, 3001);
    assert_eq!(r.crashes, alone.iter().map(|a| a.crashes).sum::<u64>());
    assert!(r.crashes > 0);
    assert_eq!(r.first_crash, alone[0].first_crash);
}
