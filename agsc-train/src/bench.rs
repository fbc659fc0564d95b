//! Throughput measurements shared by `agsc bench` and the criterion benches.

use std::time::Instant;

use crate::sim::{Env, StepError};

/// A timed run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BenchResult {
    /// Total environment steps over all threads.
    pub steps: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// `steps / seconds`.
    pub steps_per_second: f64,
}

/// A tiny deterministic generator for benchmark actions (xorshift64*).
#[derive(Clone, Debug)]
pub struct ActionRng(u64);

impl ActionRng {
    /// A generator from a seed (0 is mapped to a fixed non-zero state).
    pub fn new(seed: u64) -> ActionRng {
        ActionRng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    /// Next value in `[0, 1)`.
    #[inline]
    pub fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Fills random UAV actions and random *valid* UGV choices for `env`'s next step.
    pub fn actions(&mut self, env: &Env, uav: &mut [[f64; 2]], ugv: &mut [usize]) {
        for a in uav.iter_mut() {
            *a = [self.unit(), self.unit()];
        }
        for (g, c) in ugv.iter_mut().enumerate() {
            let mask = env.mask(g);
            let n = mask.iter().filter(|&&m| m).count().max(1);
            let pick = ((self.unit() * n as f64) as usize).min(n - 1);
            *c = mask
                .iter()
                .enumerate()
                .filter(|(_, &m)| m)
                .nth(pick)
                .map(|(i, _)| i)
                .unwrap_or(0);
        }
    }
}

/// Runs `steps` steps of random valid actions on `envs`, round-robin (one step of each in turn),
/// resetting each at its episode end. Returns the number of steps taken.
pub fn run_random(envs: &mut [Env], steps: u64, seed: u64) -> Result<u64, StepError> {
    let Some(first) = envs.first() else {
        return Ok(0);
    };
    let sc = *first.scenario();
    let mut rng = ActionRng::new(seed);
    let mut uav = vec![[0.0; 2]; sc.num_uav];
    let mut ugv = vec![0usize; sc.num_ugv];
    for (i, e) in envs.iter_mut().enumerate() {
        e.reset(seed + i as u64);
    }
    let n = envs.len() as u64;
    for s in 0..steps {
        let e = &mut envs[(s % n) as usize];
        rng.actions(e, &mut uav, &mut ugv);
        if e.step(&uav, &ugv)? {
            e.reset(seed);
        }
    }
    Ok(steps)
}

/// Steps per second of `threads` threads, each stepping its own `envs_per_thread` copies of
/// `env` round-robin for `steps` steps. One step = every agent acts and every observation is
/// built.
pub fn env_steps_per_second(
    env: &Env,
    steps: u64,
    threads: usize,
    envs_per_thread: usize,
) -> Result<BenchResult, StepError> {
    let threads = threads.max(1);
    let per = envs_per_thread.max(1);
    let start = Instant::now();
    let total = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let mut envs = vec![env.clone(); per];
                s.spawn(move || run_random(&mut envs, steps, 1 + (t * per) as u64))
            })
            .collect();
        let mut total = 0;
        for h in handles {
            total += h.join().expect("benchmark thread panicked")?;
        }
        Ok::<u64, StepError>(total)
    })?;
    let seconds = start.elapsed().as_secs_f64();
    Ok(BenchResult {
        steps: total,
        seconds,
        steps_per_second: total as f64 / seconds,
    })
}
