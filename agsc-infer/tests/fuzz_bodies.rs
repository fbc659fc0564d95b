//! The cargo-fuzz targets' bodies (`fuzz/bodies/`) on the stable toolchain: proptest feeds them
//! arbitrary bytes and mutations of the committed seed blobs. The regular test suite runs a few
//! cases; `scripts/fuzz` runs many (`AGSC_FUZZ_CASES`), and runs real coverage-guided fuzzing
//! with cargo-fuzz where a nightly toolchain is available.

#[path = "../fuzz/bodies/agent_bytes.rs"]
mod agent_bytes;
#[path = "../fuzz/bodies/from_bytes.rs"]
mod from_bytes;

use proptest::prelude::*;

fn cases() -> u32 {
    std::env::var("AGSC_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

fn seeds() -> Vec<Vec<u8>> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds/from_bytes");
    let mut out: Vec<Vec<u8>> = std::fs::read_dir(&dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter_map(|e| std::fs::read(e.path()).ok())
                .collect()
        })
        .unwrap_or_default();
    out.sort();
    out
}

#[test]
fn the_committed_seeds_run() {
    let s = seeds();
    assert!(s.len() >= 24, "{} seeds", s.len());
    for seed in &s {
        from_bytes::run(seed);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn from_bytes_on_arbitrary_bytes(data in proptest::collection::vec(any::<u8>(), 0..1500)) {
        from_bytes::run(&data);
    }

    #[test]
    fn from_bytes_on_mutated_seeds(pick in any::<usize>(), edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8)) {
        let s = seeds();
        let mut data = s[pick % s.len()].clone();
        for (at, b) in edits {
            if data.is_empty() { break; }
            let i = at % data.len();
            data[i] ^= b;
        }
        from_bytes::run(&data);
    }

    #[test]
    fn agent_bytes_on_arbitrary_streams(data in proptest::collection::vec(any::<u8>(), 0..3000)) {
        agent_bytes::run(&data);
    }
}
