//! The Random baseline: every slot each UAV draws its action uniformly from `[0, 1)²` (heading
//! fraction, speed fraction) and each UGV draws one of its **unmasked** candidates uniformly.
//!
//! Episode `e` draws from its own ChaCha8 stream keyed by `e`, so an episode is reproducible
//! on its own: the deterministic episode of `agsc eval --algo random` is episode 0 and the
//! statistics are over episodes `1..=N`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::learn::agent::mix_seed;
use crate::sim::replay::{ActionFile, ActionRow};
use crate::sim::{Env, StepError};

/// Tag mixed into the episode number to key the Random baseline's stream (distinct from the
/// learners' streams).
const RANDOM_TAG: u64 = 0x5241_4e44; // "RAND"

/// The random generator of episode `episode`.
pub fn episode_rng(episode: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix_seed(episode, RANDOM_TAG))
}

/// One uniformly drawn UAV action in `[0, 1)²`.
pub fn uav_action(rng: &mut ChaCha8Rng) -> [f64; 2] {
    [rng.gen::<f64>(), rng.gen::<f64>()]
}

/// A uniformly drawn index among the `true` entries of `mask`; `None` if every entry is
/// masked (the simulator's candidate lists always keep "stay", so this does not happen on
/// the built-in campuses).
pub fn ugv_choice(rng: &mut ChaCha8Rng, mask: &[bool]) -> Option<usize> {
    let n = mask.iter().filter(|&&m| m).count();
    if n == 0 {
        return None;
    }
    let pick = rng.gen_range(0..n);
    mask.iter()
        .enumerate()
        .filter(|(_, &m)| m)
        .nth(pick)
        .map(|(i, _)| i)
}

/// Plays one Random episode on `env` (reset with `episode`, stream [`episode_rng`]) and returns
/// its actions.
///
/// # Errors
/// A refused action: only if a UGV has no unmasked candidate at all.
pub fn episode(env: &mut Env, episode: u64) -> Result<ActionFile, StepError> {
    env.reset(episode);
    let sc = *env.scenario();
    let mut rng = episode_rng(episode);
    let mut rows = Vec::with_capacity(sc.num_slots);
    let mut uav = vec![[0.0; 2]; sc.num_uav];
    let mut ugv = vec![0usize; sc.num_ugv];
    loop {
        for a in uav.iter_mut() {
            *a = uav_action(&mut rng);
        }
        for (g, c) in ugv.iter_mut().enumerate() {
            // No unmasked candidate: send 0 and let the simulator name the refusal.
            *c = ugv_choice(&mut rng, env.mask(g)).unwrap_or(0);
        }
        rows.push(ActionRow {
            uav: uav.clone(),
            ugv: ugv.clone(),
        });
        if env.step(&uav, &ugv)? {
            break;
        }
    }
    Ok(ActionFile {
        num_uav: sc.num_uav,
        num_ugv: sc.num_ugv,
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_env;
    use agsc_core::{Campus, Profile};

    #[test]
    fn ugv_choice_is_uniform_over_unmasked_candidates() {
        let mask = [
            true, false, true, true, false, false, true, false, false, true,
        ];
        let mut rng = episode_rng(7);
        let mut counts = [0usize; 10];
        let draws = 50_000;
        for _ in 0..draws {
            counts[ugv_choice(&mut rng, &mask).unwrap()] += 1;
        }
        let expect = draws as f64 / 5.0;
        let mut chi2 = 0.0;
        for (i, &c) in counts.iter().enumerate() {
            if mask[i] {
                chi2 += (c as f64 - expect).powi(2) / expect;
            } else {
                assert_eq!(c, 0, "masked candidate {i} was chosen");
            }
        }
        // 4 degrees of freedom: P(chi2 > 18.47) = 0.001.
        assert!(chi2 < 18.47, "chi2 {chi2}, counts {counts:?}");
        assert_eq!(ugv_choice(&mut rng, &[false; 4]), None);
    }

    #[test]
    fn uav_actions_are_uniform_on_the_unit_square() {
        let mut rng = episode_rng(3);
        let bins = 10;
        let mut counts = vec![0usize; bins * bins];
        let draws = 100_000;
        for _ in 0..draws {
            let a = uav_action(&mut rng);
            assert!((0.0..1.0).contains(&a[0]) && (0.0..1.0).contains(&a[1]));
            let (i, j) = ((a[0] * bins as f64) as usize, (a[1] * bins as f64) as usize);
            counts[i * bins + j] += 1;
        }
        let expect = draws as f64 / (bins * bins) as f64;
        let chi2: f64 = counts
            .iter()
            .map(|&c| (c as f64 - expect).powi(2) / expect)
            .sum();
        // 99 degrees of freedom: P(chi2 > 148.2) = 0.001.
        assert!(chi2 < 148.2, "chi2 {chi2}");
    }

    #[test]
    fn episodes_respect_masks_and_are_seeded() {
        for campus in Campus::ALL {
            let mut env = load_env(campus, Profile::Reference, None).unwrap();
            let a = episode(&mut env, 5).unwrap();
            let sc = *env.scenario();
            assert_eq!(a.rows.len(), sc.num_slots);
            // Re-walk the episode checking each UGV choice against the mask of its state.
            env.reset(5);
            for row in &a.rows {
                for (g, &c) in row.ugv.iter().enumerate() {
                    assert!(env.mask(g)[c], "{campus:?}: masked choice {c}");
                }
                env.step(&row.uav, &row.ugv).unwrap();
            }
            let again = episode(&mut env, 5).unwrap();
            assert_eq!(a, again, "same episode seed must give the same actions");
            let other = episode(&mut env, 6).unwrap();
            assert_ne!(a, other, "another episode seed must draw other actions");
        }
    }
}
