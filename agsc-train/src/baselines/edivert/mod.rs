//! e-Divert (Liu et al., "Distributed and Energy-Efficient Mobile Crowdsensing with Charging
//! Stations by Deep Reinforcement Learning", IEEE TMC 20(1), 2021): MADDPG with an LSTM over
//! the last observations, n-step returns, prioritized replay and Ape-X actor workers, on dfdx
//! autodiff. `agsc train --algo e-divert`; docs/baselines.md has every choice.
//!
//! * [`config`] — [`EDivertConfig`](config::EDivertConfig): the published values as defaults,
//!   foreign keys refused.
//! * [`replay`] — sum tree and prioritized replay (α = 0.5, new transitions at max priority,
//!   `|δ| + ε` after each update).
//! * [`nstep`] — n-step returns (n = 5) that never cross an episode end.
//! * [`lstm`] — the layer-normalised LSTM cell, gradient-checked.
//! * [`tensor`] — the dfdx plumbing: tensor aliases, tape splitting, the dense layer.
//! * [`nets`] — encoder + LSTM + MLP networks, per-tensor clipping, Adam, soft updates.
//! * [`store`] — the episodes and the per-agent prioritized slots that point into them.
//! * [`policy`] — squashed-Gaussian UAV and masked Gumbel-softmax UGV actions.
//! * [`trainer`] — workers, the MADDPG update, run directory, checkpoints, `agsc train`.
//! * [`eval`] — `agsc eval --run` on an e-Divert run directory.

pub mod config;
pub mod eval;
pub mod lstm;
pub mod nets;
pub mod nstep;
pub mod policy;
pub mod replay;
pub mod store;
pub mod tensor;
pub mod trainer;

/// Whether `agsc train` means e-Divert: `--algo e-divert`, a `--config` file with
/// `algo = "e-divert"`, or `--resume` of an e-Divert run directory. `algo_given` says whether
/// any `--algo` was passed.
///
/// # Errors
/// An unreadable file, or `--algo` naming a learner while the file says e-divert (or the
/// reverse).
pub fn wants_edivert(
    algo_is_edivert: bool,
    algo_given: bool,
    config: Option<&std::path::Path>,
    resume: Option<&std::path::Path>,
) -> Result<bool, config::EDivertConfigError> {
    let file_says = match (config, resume) {
        (Some(p), _) => config::algo_of_file(p)?.map(|a| (p.to_path_buf(), a)),
        (None, Some(d)) => {
            let p = d.join("config.toml");
            config::algo_of_file(&p)?.map(|a| (p, a))
        }
        (None, None) => None,
    };
    match file_says {
        Some((p, a)) => {
            let file_ed = a == config::ALGO_NAME;
            if algo_given && file_ed != algo_is_edivert {
                return Err(config::EDivertConfigError::Invalid(format!(
                    "--algo contradicts algo = \"{a}\" in {}",
                    p.display()
                )));
            }
            Ok(file_ed)
        }
        None => Ok(algo_is_edivert),
    }
}
