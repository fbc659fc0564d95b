//! The vehicle crates must build for a Cortex-M4F without std or an allocator.
//!
//! Needs the target (`rustup target add thumbv7em-none-eabihf`) and takes a while, so it is
//! ignored by default: `cargo test -p agsc-infer --test no_std_build -- --ignored`.

use std::process::Command;

#[test]
#[ignore = "cross-compiles for thumbv7em-none-eabihf; run with --ignored"]
fn builds_for_thumbv7em_none_eabihf() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    // A separate target directory: the outer `cargo test` holds the lock on the default one.
    let target_dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../target/no-std-check");
    let status = Command::new(cargo)
        .current_dir(root)
        .args([
            "build",
            "--release",
            "-p",
            "agsc-infer",
            "-p",
            "agsc-core",
            "--target",
            "thumbv7em-none-eabihf",
            "--target-dir",
            target_dir,
        ])
        .status()
        .expect("cargo runs");
    assert!(status.success(), "no_std build failed");
}
