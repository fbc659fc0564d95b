//! `cargo +nightly fuzz run agent_bytes` (from `agsc-infer/fuzz/`): arbitrary bytes on the
//! onboard agent's serial link, fed in arbitrary pieces with an arbitrary clock, must never
//! panic, and everything the agent sends must come from its own system id.
//!
//! Input: byte 0 selects UAV (even) or UGV (odd) and the piece size; then the stream. Every
//! 64th byte position also advances the clock by that byte × 37 ms.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "../bodies/agent_bytes.rs"]
mod body;

fuzz_target!(|data: &[u8]| body::run(data));
