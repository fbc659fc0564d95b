//! Blob integrity through the public API: roundtrips of real-sized blobs, every truncation and
//! byte flip of small blobs, header and dimension errors, and arbitrary bytes.

mod common;

use agsc_core::blob::{
    crc32, AgentKind, BlobError, Head, Invalid, PolicyBlob, Precision, Weights, CRC_LEN,
    FORMAT_VERSION, MIN_BLOB_LEN,
};
use agsc_infer::host::{quantize_per_channel, BlobSpec, HeadSpec};
use agsc_infer::Policy;
use common::{reseal, small_spec};
use proptest::prelude::*;

#[test]
fn crc32_test_vector() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
}

fn kinds_and_precisions() -> impl Iterator<Item = (AgentKind, Precision)> {
    [AgentKind::Uav, AgentKind::Ugv]
        .into_iter()
        .flat_map(|k| [Precision::F32, Precision::Int8].map(|p| (k, p)))
}

#[test]
fn full_size_roundtrip_preserves_every_field() {
    for (kind, precision) in kinds_and_precisions() {
        let spec = BlobSpec::example(kind, 3);
        let bytes = spec.encode(precision).unwrap();
        let blob = PolicyBlob::from_bytes(&bytes).unwrap();
        assert_eq!(blob.version, FORMAT_VERSION);
        assert_eq!(blob.scenario.campus, "purdue");
        assert_eq!(blob.dims, spec.dims);
        assert_eq!(blob.agent, spec.agent);
        assert_eq!(blob.obs, spec.obs);
        assert_eq!(blob.frame, spec.frame);
        assert_eq!(blob.precision(), Some(precision));
        for (i, p) in spec.pois.iter().enumerate() {
            assert_eq!(blob.poi(i), Some(*p));
        }
        let layers: Vec<_> = blob.actor.layers().collect();
        let spec_layers = spec.actor.layers();
        assert_eq!(layers.len(), spec_layers.len());
        for (layer, dense) in layers.iter().zip(&spec_layers) {
            assert_eq!(layer.in_len(), dense.in_dim);
            assert_eq!(layer.out_len(), dense.out_dim);
            assert_eq!(layer.activation, dense.activation);
            let (_, scales) = quantize_per_channel(&dense.weights, dense.out_dim, dense.in_dim);
            for (o, (&bias, &scale)) in dense.bias.iter().zip(&scales).enumerate() {
                assert_eq!(layer.bias(o), Some(bias));
                for i in 0..dense.in_dim {
                    let w = layer.weight(o, i).unwrap();
                    let exact = dense.weights[o * dense.in_dim + i];
                    match layer.weights {
                        Weights::F32 { .. } => assert_eq!(w, exact),
                        Weights::Int8 { .. } => {
                            assert!((w - exact).abs() <= scale * 0.5 + 1e-9, "{o} {i}")
                        }
                    }
                }
            }
        }
        match (&blob.actor.head, &spec.actor.head) {
            (Head::BetaMean { action_dim, .. }, HeadSpec::BetaMean { .. }) => {
                assert_eq!(*action_dim, 2)
            }
            (Head::MaskedArgmax { n, .. }, HeadSpec::MaskedArgmax { .. }) => assert_eq!(*n, 10),
            _ => panic!("head kind changed"),
        }
        match (&blob.road, &spec.road) {
            (None, None) => {}
            (Some(road), Some(rs)) => {
                assert_eq!(usize::from(road.num_nodes), rs.nodes.len());
                for (n, xy) in rs.nodes.iter().enumerate() {
                    assert_eq!(road.node(n), Some(*xy));
                    for (j, &(idx, len)) in rs.candidates[n].iter().enumerate() {
                        let c = road.candidate(n, j).unwrap();
                        assert_eq!((c.node, c.length), (idx, len));
                    }
                }
            }
            _ => panic!("road grid presence changed"),
        }
        // Re-encoding the decoded blob reproduces the bytes exactly.
        let mut again = vec![0u8; bytes.len()];
        assert_eq!(blob.encode_into(&mut again), Ok(bytes.len()));
        assert_eq!(again, bytes);
        // Zero-copy: the weights point into the input buffer.
        let range = bytes.as_ptr_range();
        let (Weights::F32 { weights, .. } | Weights::Int8 { weights, .. }) =
            blob.actor.trunk[0].weights;
        assert!(range.contains(&weights.as_ptr()));
    }
}

#[test]
fn int8_blob_is_about_a_quarter_of_f32() {
    let spec = BlobSpec::example(AgentKind::Uav, 1);
    let f = spec.encode(Precision::F32).unwrap().len();
    let q = spec.encode(Precision::Int8).unwrap().len();
    assert!(q * 3 < f, "{q} vs {f}");
}

#[test]
fn every_truncation_is_rejected() {
    for (kind, precision) in kinds_and_precisions() {
        let bytes = small_spec(kind, 1, &[5, 4]).encode(precision).unwrap();
        for len in 0..bytes.len() {
            let err = Policy::from_bytes(&bytes[..len]).unwrap_err();
            if len < MIN_BLOB_LEN {
                assert_eq!(err, BlobError::TooShort { len });
            } else {
                assert!(matches!(err, BlobError::CrcMismatch { .. }), "{len}: {err}");
            }
        }
        assert!(Policy::from_bytes(&bytes).is_ok());
    }
}

#[test]
fn every_byte_flip_is_rejected() {
    for (kind, precision) in kinds_and_precisions() {
        let mut bytes = small_spec(kind, 2, &[5]).encode(precision).unwrap();
        for i in 0..bytes.len() {
            for flip in [0x01u8, 0x10, 0x80, 0xFF] {
                bytes[i] ^= flip;
                let err = Policy::from_bytes(&bytes).unwrap_err();
                if i < 4 {
                    assert_eq!(err, BlobError::BadMagic, "{i}");
                } else {
                    assert!(matches!(err, BlobError::CrcMismatch { .. }), "{i}: {err}");
                }
                bytes[i] ^= flip;
            }
        }
        assert!(Policy::from_bytes(&bytes).is_ok());
    }
}

#[test]
fn wrong_magic_and_version() {
    let good = small_spec(AgentKind::Uav, 3, &[4])
        .encode(Precision::F32)
        .unwrap();
    let mut magic = good.clone();
    magic[..4].copy_from_slice(b"AGSD");
    reseal(&mut magic);
    assert_eq!(Policy::from_bytes(&magic), Err(BlobError::BadMagic));
    // Readable: 1..=FORMAT_VERSION (3 since the circular-mean head); 0 and anything newer
    // are refused.
    let newer = u8::try_from(agsc_core::blob::FORMAT_VERSION + 1).unwrap();
    for version in [0u8, newer, 0x7F] {
        let mut v = good.clone();
        v[4] = version;
        reseal(&mut v);
        assert_eq!(
            Policy::from_bytes(&v),
            Err(BlobError::UnsupportedVersion {
                found: u16::from(version)
            })
        );
    }
    // A two-byte varint version (300 = 0xAC 0x02) is read as such, not as version 44.
    let mut v = good[..5].to_vec();
    v[4] = 0xAC;
    v.push(0x02);
    v.extend_from_slice(&good[5..]);
    reseal(&mut v);
    assert_eq!(
        Policy::from_bytes(&v),
        Err(BlobError::UnsupportedVersion { found: 300 })
    );
    // A lone CRC over nothing is "too short"; the minimal header with a good CRC is malformed.
    let mut tiny = b"AGSC\x01".to_vec();
    tiny.extend_from_slice(&crc32(b"AGSC\x01").to_le_bytes());
    assert_eq!(tiny.len(), MIN_BLOB_LEN);
    assert_eq!(Policy::from_bytes(&tiny), Err(BlobError::Malformed));
}

#[test]
fn inconsistent_specs_are_refused_by_the_encoder() {
    let base = small_spec(AgentKind::Ugv, 4, &[6, 5]);
    let mut obs_dim = base.clone();
    obs_dim.dims.obs_dim = 18;
    assert_eq!(
        obs_dim.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::ObsDim {
            expected: 17,
            found: 18
        }))
    );
    let mut chain = base.clone();
    chain.actor.trunk[1].in_dim = 7;
    chain.actor.trunk[1].weights.extend([0.0; 5]);
    assert_eq!(
        chain.encode(Precision::Int8),
        Err(BlobError::Invalid(Invalid::LayerChain { layer: 1 }))
    );
    let mut weights = base.clone();
    weights.actor.trunk[0].weights.pop();
    assert_eq!(
        weights.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::WeightBytes { layer: 0 }))
    );
    let mut bias = base.clone();
    bias.actor.trunk[0].bias.push(0.0);
    assert_eq!(
        bias.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::BiasBytes { layer: 0 }))
    );
    let mut nan = base.clone();
    nan.actor.trunk[0].weights[3] = f32::NAN;
    assert_eq!(
        nan.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::NonFinite { layer: 0 }))
    );
    let mut actions = base.clone();
    actions.dims.ugv_actions = 4;
    assert_eq!(
        actions.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::HeadDims))
    );
    let mut cand = base.clone();
    cand.road.as_mut().unwrap().candidates[2][1].0 = 4;
    assert_eq!(
        cand.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::CandidateIndex { node: 2 }))
    );
    let mut stay = base.clone();
    stay.road.as_mut().unwrap().candidates[1][0] = (1, 5.0);
    assert_eq!(
        stay.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::CandidateLength { node: 1 }))
    );
    let mut road = base.clone();
    road.road = None;
    assert_eq!(
        road.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::AgentKind))
    );
    let mut kind = base;
    kind.agent.index = 0;
    assert_eq!(
        kind.encode(Precision::F32),
        Err(BlobError::Invalid(Invalid::AgentKind))
    );
}

/// Edits the `obs_dim` field in encoded bytes: it follows magic, version, campus (len + bytes),
/// profile, num_uav, num_ugv, num_poi, num_subchannel — all one byte for the small spec.
#[test]
fn inconsistent_dims_in_sealed_bytes_are_rejected_by_the_decoder() {
    let mut bytes = small_spec(AgentKind::Uav, 5, &[4])
        .encode(Precision::F32)
        .unwrap();
    let campus_len = usize::from(bytes[5]);
    let obs_dim_at = 5 + 1 + campus_len + 1 + 4;
    assert_eq!(bytes[obs_dim_at], 17);
    bytes[obs_dim_at] = 16;
    reseal(&mut bytes);
    assert_eq!(
        Policy::from_bytes(&bytes),
        Err(BlobError::Invalid(Invalid::ObsDim {
            expected: 17,
            found: 16
        }))
    );
    // num_poi 3 → 2 with obs_dim left at 17.
    bytes[obs_dim_at] = 17;
    bytes[obs_dim_at - 2] = 2;
    reseal(&mut bytes);
    assert_eq!(
        Policy::from_bytes(&bytes),
        Err(BlobError::Invalid(Invalid::ObsDim {
            expected: 14,
            found: 17
        }))
    );
}

#[test]
fn trailing_bytes_before_the_crc_are_rejected() {
    let good = small_spec(AgentKind::Ugv, 6, &[3])
        .encode(Precision::Int8)
        .unwrap();
    let mut long = good[..good.len() - CRC_LEN].to_vec();
    long.extend_from_slice(&[0xAA; 3]);
    long.extend_from_slice(&[0; CRC_LEN]);
    reseal(&mut long);
    assert_eq!(
        Policy::from_bytes(&long),
        Err(BlobError::TrailingBytes { extra: 3 })
    );
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let _ = Policy::from_bytes(&bytes);
    }

    #[test]
    fn arbitrary_sealed_bodies_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..1024)) {
        let mut bytes = b"AGSC\x01".to_vec();
        bytes.extend_from_slice(&tail);
        bytes.extend_from_slice(&[0; CRC_LEN]);
        reseal(&mut bytes);
        let _ = Policy::from_bytes(&bytes);
    }

    /// Random edits of a valid blob, resealed so they get past the CRC: decoding never panics,
    /// and whatever still decodes can be run without panicking.
    #[test]
    fn resealed_mutations_never_panic(
        ugv in any::<bool>(),
        int8 in any::<bool>(),
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        obs_value in -2.0f32..2.0,
    ) {
        let kind = if ugv { AgentKind::Ugv } else { AgentKind::Uav };
        let precision = if int8 { Precision::Int8 } else { Precision::F32 };
        let mut bytes = small_spec(kind, 7, &[4, 3]).encode(precision).unwrap();
        let body = bytes.len() - CRC_LEN;
        for (pos, value) in edits {
            bytes[pos % body] = value;
        }
        reseal(&mut bytes);
        let decoded = Policy::from_bytes(&bytes);
        if let Ok(policy) = decoded {
            let mut scratch = agsc_infer::Scratch::<64>::new();
            let obs = vec![obs_value; policy.obs_dim()];
            let mask = vec![true; policy.mask_len()];
            let _ = policy.act(&obs, &mask, &mut scratch);
        }
    }
}
