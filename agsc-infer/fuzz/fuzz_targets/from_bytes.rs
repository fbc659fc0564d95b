//! `cargo +nightly fuzz run from_bytes corpus/from_bytes seeds/from_bytes` (from
//! `agsc-infer/fuzz/`): decoding arbitrary bytes must never panic, and whatever decodes must run
//! without panicking. `seeds/from_bytes` holds small valid blobs (UAV/UGV, f32/int8, 0–2 hidden
//! layers) in both modes; without them the fuzzer rarely gets past the magic and the CRC.
//!
//! The first byte selects how the input is used: even = raw bytes, odd = the rest is a body that
//! gets a valid CRC appended, so the fuzzer reaches the postcard decoder and the validation.
#![no_main]

use agsc_core::blob::crc32;
use agsc_infer::{Policy, Scratch};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let mut sealed;
    let bytes = if mode % 2 == 0 {
        rest
    } else {
        sealed = rest.to_vec();
        sealed.extend_from_slice(&crc32(rest).to_le_bytes());
        &sealed[..]
    };
    let decoded = Policy::from_bytes(bytes);
    if let Ok(policy) = decoded {
        let obs = vec![0.5f32; policy.obs_dim()];
        let mask = vec![true; policy.mask_len()];
        let mut scratch = Box::new(Scratch::<1024>::new());
        let _ = policy.act(&obs, &mask, &mut scratch);
    }
});
