//! Throughput measurements shared by `agsc bench` and the criterion benches.

use std::time::Instant;

use crate::sim::{Env, StepError};

/// Why a throughput measurement was refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A count that must be positive is zero.
    #[error("{0} must be at least 1")]
    Zero(&'static str),
    /// More threads than cores without the override.
    #[error(
        "--threads {threads} is more than this machine's {cores} cores (a throughput measured \
         that way is not the machine's); pass --allow-threads-above-cores to measure it anyway"
    )]
    ThreadsAboveCores {
        /// Requested threads.
        threads: usize,
        /// Cores.
        cores: usize,
    },
    /// Above the hard limit.
    #[error("{what} {value} is above the limit of {max}")]
    TooMany {
        /// The flag.
        what: &'static str,
        /// Requested.
        value: usize,
        /// Limit.
        max: usize,
    },
    /// An environment refused a step.
    #[error(transparent)]
    Step(#[from] StepError),
}

/// Most threads a measurement may use, even with the override.
pub const MAX_BENCH_THREADS: usize = 256;
/// Most environments per thread.
pub const MAX_ENVS_PER_THREAD: usize = 4096;

/// Checks the thread and environment counts of a measurement before anything is spawned or
/// allocated: both positive, within the limits, and threads ≤ cores unless `allow_above_cores`.
///
/// # Errors
/// [`BenchError`] naming the flag.
pub fn check_counts(
    threads: usize,
    envs_per_thread: usize,
    allow_above_cores: bool,
) -> Result<(), BenchError> {
    if threads == 0 {
        return Err(BenchError::Zero("--threads"));
    }
    if envs_per_thread == 0 {
        return Err(BenchError::Zero("--envs-per-thread"));
    }
    if threads > MAX_BENCH_THREADS {
        return Err(BenchError::TooMany {
            what: "--threads",
            value: threads,
            max: MAX_BENCH_THREADS,
        });
    }
    if envs_per_thread > MAX_ENVS_PER_THREAD {
        return Err(BenchError::TooMany {
            what: "--envs-per-thread",
            value: envs_per_thread,
            max: MAX_ENVS_PER_THREAD,
        });
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if threads > cores && !allow_above_cores {
        return Err(BenchError::ThreadsAboveCores { threads, cores });
    }
    Ok(())
}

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
/// built. Both counts must be positive (a zero is refused, not rounded up); callers check the
/// core count with [`check_counts`].
///
/// # Errors
/// [`BenchError::Zero`] or [`BenchError::TooMany`], or a refused step.
pub fn env_steps_per_second(
    env: &Env,
    steps: u64,
    threads: usize,
    envs_per_thread: usize,
) -> Result<BenchResult, BenchError> {
    check_counts(threads, envs_per_thread, true)?;
    let per = envs_per_thread;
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
        Ok::<u64, BenchError>(total)
    })?;
    let seconds = start.elapsed().as_secs_f64();
    Ok(BenchResult {
        steps: total,
        seconds,
        steps_per_second: total as f64 / seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 9 item 8: zero threads or environments per thread used to report a throughput.
    #[test]
    fn zero_and_excessive_counts_are_refused() {
        let env = crate::scenario::load_env(
            agsc_core::Campus::Purdue,
            agsc_core::Profile::Reference,
            None,
        )
        .unwrap();
        let e = env_steps_per_second(&env, 10, 0, 4).unwrap_err();
        assert!(
            e.to_string().contains("--threads must be at least 1"),
            "{e}"
        );
        let e = env_steps_per_second(&env, 10, 1, 0).unwrap_err();
        assert!(
            e.to_string()
                .contains("--envs-per-thread must be at least 1"),
            "{e}"
        );
        let e = env_steps_per_second(&env, 10, 100_000, 1).unwrap_err();
        assert!(e.to_string().contains("limit"), "{e}");
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let e = check_counts(cores + 1, 1, false).unwrap_err();
        assert!(e.to_string().contains("--allow-threads-above-cores"), "{e}");
        check_counts(cores + 1, 1, true).unwrap();
        assert_eq!(env_steps_per_second(&env, 10, 1, 2).unwrap().steps, 10);
    }
}
