//! Forward pass: f32 against an independent f64 reference, int8 against f32, heads, masking,
//! input errors and determinism.

mod common;

use agsc_core::blob::{Activation, AgentKind, Precision};
use agsc_infer::host::{ActorSpec, BlobSpec, DenseSpec, HeadSpec, SplitMix64};
use agsc_infer::{Action, InferError, Policy, Scratch};
use common::{
    random_obs, reference_beta_mean, reference_circular_mean, reference_head_outputs, small_spec,
};

const OBS: usize = 316;

fn policy_outputs(policy: &Policy<'_>, obs: &[f32]) -> Vec<f32> {
    let mut scratch = Scratch::<OBS>::new();
    policy.head_outputs(obs, &mut scratch).unwrap().to_vec()
}

#[test]
fn f32_forward_matches_f64_reference() {
    let mut rng = SplitMix64(11);
    for kind in [AgentKind::Uav, AgentKind::Ugv] {
        for seed in 0..3 {
            let spec = BlobSpec::example(kind, seed);
            let bytes = spec.encode(Precision::F32).unwrap();
            let policy = Policy::from_bytes(&bytes).unwrap();
            let mut scratch = Scratch::<OBS>::for_policy(&policy).unwrap();
            for _ in 0..20 {
                let obs = random_obs(&mut rng, OBS);
                let expected = reference_head_outputs(&spec.actor, &obs);
                let got = policy_outputs(&policy, &obs);
                assert_eq!(got.len(), expected.len());
                for (g, e) in got.iter().zip(&expected) {
                    assert!((f64::from(*g) - e).abs() <= 1e-5, "{kind:?}: {g} vs {e}");
                }
                let mask = vec![true; policy.mask_len()];
                match policy.act(&obs, &mask, &mut scratch).unwrap() {
                    Action::Uav { heading, speed } => {
                        let eh = reference_beta_mean(expected[0], expected[2]);
                        let es = reference_beta_mean(expected[1], expected[3]);
                        assert!((f64::from(heading) - eh).abs() <= 1e-5);
                        assert!((f64::from(speed) - es).abs() <= 1e-5);
                    }
                    Action::Ugv { choice } => {
                        let best = expected.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                        // The chosen logit is the maximum (up to f32 rounding of near-ties).
                        assert!(expected[usize::from(choice)] >= best - 1e-5);
                    }
                }
            }
        }
    }
}

#[test]
fn relu_identity_and_empty_trunks_match_reference() {
    let mut rng = SplitMix64(12);
    let mut spec = small_spec(AgentKind::Uav, 9, &[]);
    for trunk in [
        vec![],
        vec![
            DenseSpec::uniform_init(17, 33, Activation::Relu, &mut rng),
            DenseSpec::uniform_init(33, 8, Activation::Identity, &mut rng),
        ],
        vec![
            DenseSpec::uniform_init(17, 1, Activation::Tanh, &mut rng),
            DenseSpec::uniform_init(1, 40, Activation::Relu, &mut rng),
            DenseSpec::uniform_init(40, 17, Activation::Tanh, &mut rng),
            DenseSpec::uniform_init(17, 5, Activation::Relu, &mut rng),
        ],
    ] {
        let h = trunk.last().map_or(17, |l| l.out_dim);
        spec.actor = ActorSpec {
            trunk,
            head: HeadSpec::BetaMean {
                alpha: DenseSpec::uniform_init(h, 2, Activation::Identity, &mut rng),
                beta: DenseSpec::uniform_init(h, 2, Activation::Identity, &mut rng),
            },
        };
        let bytes = spec.encode(Precision::F32).unwrap();
        let policy = Policy::from_bytes(&bytes).unwrap();
        for _ in 0..20 {
            let obs: Vec<f32> = (0..17).map(|_| rng.uniform(-3.0, 3.0)).collect();
            let expected = reference_head_outputs(&spec.actor, &obs);
            for (g, e) in policy_outputs(&policy, &obs).iter().zip(&expected) {
                assert!((f64::from(*g) - e).abs() <= 1e-5, "{g} vs {e}");
            }
        }
    }
}

#[test]
fn int8_tracks_f32_on_random_pytorch_initialised_actors() {
    let mut rng = SplitMix64(13);
    let (mut agree, mut total, mut worst_uav) = (0usize, 0usize, 0.0f32);
    for seed in 0..5 {
        for kind in [AgentKind::Uav, AgentKind::Ugv] {
            let spec = BlobSpec::example(kind, 100 + seed);
            let f = spec.encode(Precision::F32).unwrap();
            let q = spec.encode(Precision::Int8).unwrap();
            let (pf, pq) = (
                Policy::from_bytes(&f).unwrap(),
                Policy::from_bytes(&q).unwrap(),
            );
            assert_eq!(pq.precision(), Some(Precision::Int8));
            let mut scratch = Scratch::<OBS>::new();
            for _ in 0..100 {
                let obs = random_obs(&mut rng, OBS);
                let mask: Vec<bool> = (0..pf.mask_len())
                    .map(|j| j == 0 || rng.next_f32() < 0.8)
                    .collect();
                let a = pf.act(&obs, &mask, &mut scratch).unwrap();
                let b = pq.act(&obs, &mask, &mut scratch).unwrap();
                match (a, b) {
                    (
                        Action::Uav { heading, speed },
                        Action::Uav {
                            heading: h8,
                            speed: s8,
                        },
                    ) => {
                        worst_uav = worst_uav.max((heading - h8).abs()).max((speed - s8).abs());
                    }
                    (Action::Ugv { choice }, Action::Ugv { choice: c8 }) => {
                        total += 1;
                        if choice == c8 {
                            agree += 1;
                        } else {
                            // A disagreement is only acceptable on a near-tie in f32.
                            let logits = policy_outputs(&pf, &obs);
                            let gap = (logits[usize::from(choice)] - logits[usize::from(c8)]).abs();
                            assert!(gap < 0.02, "int8 chose {c8}, f32 {choice}, gap {gap}");
                        }
                    }
                    other => panic!("action kinds differ: {other:?}"),
                }
            }
        }
    }
    // With int16 layer inputs what remains is the int8 weights' error: measured 1.8e-4 and
    // 500/500 (3.8e-4 and 499/500 with int8 inputs, when the bounds were 0.02 and 97 %).
    assert!(worst_uav <= 0.002, "worst UAV action error {worst_uav}");
    assert!(
        agree * 100 >= total * 99,
        "argmax agreement {agree}/{total}"
    );
    eprintln!("int8 vs f32: worst UAV error {worst_uav:.5}, UGV argmax agreement {agree}/{total}");
}

#[test]
fn uav_actions_are_beta_means_in_unit_interval() {
    let mut rng = SplitMix64(14);
    let spec = BlobSpec::example(AgentKind::Uav, 5);
    for precision in [Precision::F32, Precision::Int8] {
        let bytes = spec.encode(precision).unwrap();
        let policy = Policy::from_bytes(&bytes).unwrap();
        assert_eq!(policy.kind(), AgentKind::Uav);
        assert_eq!(policy.mask_len(), 0);
        assert_eq!(policy.head_len(), 4);
        assert_eq!(policy.required_width(), OBS);
        let mut scratch = Scratch::<OBS>::for_policy(&policy).unwrap();
        for _ in 0..50 {
            let obs: Vec<f32> = (0..OBS).map(|_| rng.uniform(-50.0, 50.0)).collect();
            let Action::Uav { heading, speed } = policy.act(&obs, &[], &mut scratch).unwrap()
            else {
                panic!("UAV policy gave a UGV action");
            };
            // α, β ≥ 1 keep the mean strictly inside (0, 1).
            assert!(heading > 0.0 && heading < 1.0 && speed > 0.0 && speed < 1.0);
        }
    }
}

#[test]
fn circular_head_flies_the_circular_mean_of_the_heading() {
    let mut rng = SplitMix64(15);
    let mut checked = 0;
    for seed in 0..3 {
        let mut spec = BlobSpec::example(AgentKind::Uav, seed);
        let HeadSpec::BetaMean { alpha, beta } = spec.actor.head.clone() else {
            panic!("example UAV blob without a Beta head");
        };
        spec.actor.head = HeadSpec::BetaCircularMean { alpha, beta };
        let bytes = spec.encode(Precision::F32).unwrap();
        let policy = Policy::from_bytes(&bytes).unwrap();
        assert!(matches!(
            policy.blob().actor.head,
            agsc_core::blob::Head::BetaCircularMean { .. }
        ));
        let mut scratch = Scratch::<OBS>::for_policy(&policy).unwrap();
        for _ in 0..20 {
            // Wide inputs give skewed and narrow Betas as well as broad ones.
            let obs: Vec<f32> = (0..OBS).map(|_| rng.uniform(-3.0, 3.0)).collect();
            let e = reference_head_outputs(&spec.actor, &obs);
            let Action::Uav { heading, speed } = policy.act(&obs, &[], &mut scratch).unwrap()
            else {
                panic!("UAV policy gave a UGV action");
            };
            assert!((f64::from(speed) - reference_beta_mean(e[1], e[3])).abs() <= 1e-5);
            let (turn, resultant) = reference_circular_mean(e[0], e[2]);
            assert!((0.0..=1.0).contains(&heading));
            if resultant > 0.01 {
                let d = (f64::from(heading) - turn).rem_euclid(1.0);
                assert!(d.min(1.0 - d) <= 1e-4, "{heading} against {turn}");
                checked += 1;
            }
        }
    }
    assert!(checked >= 30, "only {checked} directions compared");
}

/// A UGV actor whose logits are exactly its biases (zero weights), to pin the argmax rules.
fn bias_only_ugv(biases: [f32; 3]) -> BlobSpec {
    let mut spec = small_spec(AgentKind::Ugv, 1, &[4]);
    let HeadSpec::MaskedArgmax { logits } = &mut spec.actor.head else {
        unreachable!()
    };
    logits.weights.iter_mut().for_each(|w| *w = 0.0);
    logits.bias = biases.to_vec();
    spec
}

#[test]
fn masked_argmax_rules() {
    let obs = vec![0.5f32; 17];
    let mut scratch = Scratch::<17>::new();
    let cases: [([f32; 3], [bool; 3], u8); 7] = [
        ([0.0, 2.0, 1.0], [true, true, true], 1),
        ([0.0, 2.0, 1.0], [true, false, true], 2),
        ([0.0, 2.0, 1.0], [true, false, false], 0),
        ([5.0, 2.0, 1.0], [false, true, true], 1),
        ([1.0, 1.0, 1.0], [true, true, true], 0),
        ([0.0, 3.0, 3.0], [true, true, true], 1),
        ([9.0, 9.0, 9.0], [false, false, false], 0),
    ];
    for precision in [Precision::F32, Precision::Int8] {
        for (biases, mask, expected) in cases {
            let bytes = bias_only_ugv(biases).encode(precision).unwrap();
            let policy = Policy::from_bytes(&bytes).unwrap();
            assert_eq!(
                policy.act(&obs, &mask, &mut scratch),
                Ok(Action::Ugv { choice: expected }),
                "{biases:?} {mask:?}"
            );
        }
    }
}

#[test]
fn road_grid_mask_feeds_the_policy() {
    let spec = bias_only_ugv([0.0, 1.0, 2.0]);
    let bytes = spec.encode(Precision::F32).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let road = policy.blob().road.unwrap();
    let obs = vec![0.1f32; 17];
    let mut scratch = Scratch::<17>::new();
    let mut mask = [false; 3];
    // Node 3's third candidate is unreachable: the best remaining option is 1.
    road.fill_mask(3, &mut mask).unwrap();
    assert_eq!(mask, [true, true, false]);
    assert_eq!(
        policy.act(&obs, &mask, &mut scratch),
        Ok(Action::Ugv { choice: 1 })
    );
    road.fill_mask(0, &mut mask).unwrap();
    assert_eq!(
        policy.act(&obs, &mask, &mut scratch),
        Ok(Action::Ugv { choice: 2 })
    );
    assert_eq!(road.nearest_node(90.0, 5.0), Some(1));
}

#[test]
fn input_errors() {
    let spec = small_spec(AgentKind::Ugv, 3, &[6]);
    let bytes = spec.encode(Precision::Int8).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut scratch = Scratch::<17>::new();
    let obs = vec![0.5f32; 17];
    let mask = [true; 3];
    assert_eq!(
        policy.act(&obs[..16], &mask, &mut scratch),
        Err(InferError::ObsLength {
            expected: 17,
            found: 16
        })
    );
    assert_eq!(
        policy.act(&obs, &mask[..2], &mut scratch),
        Err(InferError::MaskLength {
            expected: 3,
            found: 2
        })
    );
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut o = obs.clone();
        o[9] = bad;
        assert_eq!(
            policy.act(&o, &mask, &mut scratch),
            Err(InferError::NonFiniteObservation { index: 9 })
        );
    }
    let mut small = Scratch::<16>::new();
    assert_eq!(
        policy.act(&obs, &mask, &mut small),
        Err(InferError::ScratchTooSmall {
            required: 17,
            capacity: 16
        })
    );
    assert!(Scratch::<16>::for_policy(&policy).is_err());
    assert_eq!(Scratch::<17>::for_policy(&policy).unwrap().capacity(), 17);
    // A UAV policy takes an empty mask.
    let uav = small_spec(AgentKind::Uav, 3, &[6])
        .encode(Precision::F32)
        .unwrap();
    let uav = Policy::from_bytes(&uav).unwrap();
    assert_eq!(
        uav.act(&obs, &mask, &mut scratch),
        Err(InferError::MaskLength {
            expected: 0,
            found: 3
        })
    );
    // Errors display a message.
    assert!(InferError::NonFiniteObservation { index: 9 }
        .to_string()
        .contains('9'));
}

#[test]
fn deterministic_and_alignment_independent() {
    let mut rng = SplitMix64(15);
    for precision in [Precision::F32, Precision::Int8] {
        let bytes = BlobSpec::example(AgentKind::Uav, 8)
            .encode(precision)
            .unwrap();
        // The same blob at an odd address: weights are read bytewise, so nothing changes.
        let mut shifted = vec![0u8; bytes.len() + 1];
        shifted[1..].copy_from_slice(&bytes);
        let (a, b) = (
            Policy::from_bytes(&bytes).unwrap(),
            Policy::from_bytes(&shifted[1..]).unwrap(),
        );
        let mut scratch = Scratch::<OBS>::new();
        for _ in 0..10 {
            let obs = random_obs(&mut rng, OBS);
            let first = a.act(&obs, &[], &mut scratch).unwrap();
            // Scratch contents from the previous call must not matter.
            let again = a.act(&obs, &[], &mut scratch).unwrap();
            let moved = b.act(&obs, &[], &mut Scratch::<400>::new()).unwrap();
            let bits = |x: Action| match x {
                Action::Uav { heading, speed } => (heading.to_bits(), speed.to_bits()),
                Action::Ugv { choice } => (u32::from(choice), 0),
            };
            assert_eq!(bits(first), bits(again));
            assert_eq!(bits(first), bits(moved));
        }
    }
}
