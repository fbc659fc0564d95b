//! Body of the `from_bytes` fuzz target, shared by cargo-fuzz (`fuzz_targets/from_bytes.rs`)
//! and the stable runner (`agsc-infer/tests/fuzz_bodies.rs`, `scripts/fuzz`).

use agsc_core::blob::crc32;
use agsc_infer::{Policy, Scratch};

/// The target: see the file docs of `fuzz_targets/from_bytes.rs`.
pub fn run(data: &[u8]) {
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
}
