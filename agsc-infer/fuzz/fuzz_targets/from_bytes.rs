//! `cargo +nightly fuzz run from_bytes corpus/from_bytes seeds/from_bytes` (from
//! `agsc-infer/fuzz/`): decoding arbitrary bytes must never panic, and whatever decodes must run
//! without panicking. `seeds/from_bytes` holds small valid blobs (UAV/UGV, f32/int8, 0–2 hidden
//! layers) in both modes; without them the fuzzer rarely gets past the magic and the CRC.
//!
//! The first byte selects how the input is used: even = raw bytes, odd = the rest is a body that
//! gets a valid CRC appended, so the fuzzer reaches the postcard decoder and the validation.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "../bodies/from_bytes.rs"]
mod body;

fuzz_target!(|data: &[u8]| body::run(data));
