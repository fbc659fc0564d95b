//! `agsc` — the command line of the agsc trainer and simulator.
//!
//! This file is the grammar (the clap types below: one variant of [`Command`] per command, with
//! its arguments in a struct) and the dispatch ([`dispatch`]); what a command does is its
//! handler in [`commands`], one function per command.

mod commands;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand, ValueEnum};

use agsc_core::{Campus, Profile};
use agsc_train::learn::config::Algo;
use agsc_train::run::Which;
use agsc_train::scenario::{load_env_with, ScenarioOverrides};

/// Train and fly multi-agent air-ground crowdsourcing policies (h/i-MADRL).
#[derive(Parser, Debug)]
#[command(name = "agsc", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print the scenario summary of a campus.
    Info(InfoArgs),
    /// Replay an action file and print the final metrics.
    Replay(ReplayArgs),
    /// Train a policy (writes config.toml, log.jsonl and checkpoint.bin into the run directory).
    Train(TrainArgs),
    /// Evaluate a trained run (or a baseline): one deterministic episode plus N stochastic ones.
    Eval(EvalArgs),
    /// Run the simulator as MAVLink vehicles (SITL) for onboard agents; see docs/mavlink.md.
    Sitl(SitlOpts),
    /// Export a trained run's actors as policy blobs for the vehicles (docs/policy-format.md).
    Export(ExportArgs),
    /// Fly one vehicle with a policy blob over MAVLink/UDP (companion-computer mode).
    Fly(FlyArgs),
    /// Studies: plan many runs from a study file, run them here or on Slurm, collect statistics.
    Study {
        #[command(subcommand)]
        cmd: agsc_train::experiments::cli::StudyCmd,
    },
    /// Figures: trajectory maps from action files, LCF angles from a run's log.
    Plot {
        #[command(subcommand)]
        cmd: agsc_train::experiments::cli::PlotCmd,
    },
    /// Measure throughput.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand, Debug)]
enum BenchWhat {
    /// Environment steps per second (one step = every agent acts and every observation is built).
    Env(BenchEnvArgs),
    /// Training throughput: transitions per second of rollout + update, and the projected
    /// time of a 1M-transition run.
    Train(BenchTrainArgs),
}

// The arguments of each command. The structs have no doc comments of their own: clap would
// show one as the command's about text, which is the doc comment of the `Command` variant.

// `agsc info`.
#[derive(clap::Args, Debug)]
struct InfoArgs {
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

// `agsc replay`.
#[derive(clap::Args, Debug)]
struct ReplayArgs {
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Action file (header `t,uav1_heading,uav1_speed,…,ugv1_choice,…`).
    #[arg(long)]
    actions: PathBuf,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

// `agsc train`.
#[derive(clap::Args, Debug)]
struct TrainArgs {
    /// Campus dataset (default: the configuration's, purdue).
    #[arg(long, value_enum)]
    campus: Option<CampusOpt>,
    /// Algorithm (default: the configuration's, hi-madrl).
    #[arg(long, value_enum)]
    algo: Option<AlgoOpt>,
    /// Transition budget over all envs (default 1,000,000).
    #[arg(long)]
    steps: Option<u64>,
    /// Master seed (default 0).
    #[arg(long)]
    seed: Option<u64>,
    /// Parallel environments (default 32).
    #[arg(long)]
    envs: Option<usize>,
    /// Run directory (default `runs/<algo>-<campus>-s<seed>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// TOML file with any subset of the training configuration.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue the run in this directory (its configuration is kept; --steps may raise the budget).
    #[arg(long, conflicts_with_all = ["config", "out"])]
    resume: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    scenario: ScenarioOverrides,
}

// `agsc eval`.
#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// Run directory (from `agsc train`, or a results directory with a policy file).
    #[arg(long, required_unless_present = "algo")]
    run: Option<PathBuf>,
    /// Evaluate a baseline instead of a run: `random` or `shortest-path` (needs --campus;
    /// the deterministic episode is episode / GA seed 0, --episodes more give the spread).
    #[arg(long, value_enum, conflicts_with = "run", requires = "campus")]
    algo: Option<AlgoOpt>,
    /// Campus of a baseline evaluation.
    #[arg(long, value_enum, requires = "algo")]
    campus: Option<CampusOpt>,
    /// shortest-path: TOML file with GA parameters (population, elites, mutation_rate,
    /// max_generations, patience, tolerance).
    #[arg(long, requires = "algo")]
    config: Option<PathBuf>,
    /// Which actors: the final ones (final-policy.bin), the best-validated ones
    /// (validated-policy.bin), the best training episode's (best-policy.bin, the reference's
    /// "best model") or the latest checkpoint's. Default: validated if the run has
    /// validated-policy.bin, else final.
    #[arg(long, value_enum)]
    policy: Option<Which>,
    /// Who flies the episodes: the trainer's networks, or the onboard runtime on the f32 /
    /// int8 blobs `agsc export` writes — then stochastic episode s is drawn by the onboard
    /// sampler with seed s, as `agsc fly --sample-seed s` and the firmware draw.
    #[arg(long, value_enum, default_value_t = commands::Runtime::Trainer)]
    runtime: commands::Runtime,
    /// Stochastic episodes.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// With --runtime f32|int8: report (and --save-actions) the episode the vehicles fly
    /// with `agsc fly --sample-seed S` instead of the deterministic one.
    #[arg(long)]
    sample_seed: Option<u64>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Write the deterministic episode as an action file (replayable with `agsc replay`).
    #[arg(long)]
    save_actions: Option<PathBuf>,
    /// With --runtime trainer: the deterministic rule of the UAVs in the deterministic
    /// episode; the default is the one the blobs, the firmware and `agsc fly` compute, the
    /// others are for comparing rules on a trained run.
    #[arg(long, value_enum, default_value_t = agsc_train::learn::rollout::DetRule::CircularMean)]
    det_rule: agsc_train::learn::rollout::DetRule,
    /// Evaluate in a changed scenario: on top of the run's (the vehicle counts must stay),
    /// or, with --algo, the scenario the baseline plans and flies in (any vehicle counts).
    #[command(flatten)]
    scenario: ScenarioOverrides,
}

// `agsc export`.
#[derive(clap::Args, Debug)]
struct ExportArgs {
    /// Run directory (from `agsc train`, or a results directory with a policy file).
    #[arg(long)]
    run: PathBuf,
    /// Which actors (as for `agsc eval`). Default: validated if the run has
    /// validated-policy.bin, else final.
    #[arg(long, value_enum)]
    policy: Option<Which>,
    /// Agent index (0-based, agent order uav1..uavU, ugv1..ugvG) or `all`.
    #[arg(long, default_value = "all")]
    agent: String,
    /// Weight format.
    #[arg(long, value_enum, default_value_t = FormatOpt::Int8)]
    format: FormatOpt,
    /// Output file (one agent) or directory (`all`: writes `<name>.<format>.blob` there).
    #[arg(long)]
    out: PathBuf,
}

// `agsc fly`.
#[derive(clap::Args, Debug)]
struct FlyArgs {
    /// Policy blob (from `agsc export`).
    #[arg(long)]
    policy: PathBuf,
    /// MAVLink address: `udpin:127.0.0.1:14540` (default) listens where PX4 SITL's vehicle 0
    /// (and `agsc sitl`'s uav1) sends first, 14540 + k for vehicle k; `udpout:127.0.0.1:PORT`
    /// sends first to a vehicle's bound port (`agsc sitl --udp-base`, 14580 + k).
    #[arg(long, default_value = "udpin:127.0.0.1:14540")]
    connect: String,
    /// Stop after this many slots (default: the scenario's episode length; 0 flies none).
    #[arg(long)]
    slots: Option<u32>,
    /// Give up when nothing arrives from the vehicle for this many seconds.
    #[arg(long, default_value_t = 30.0)]
    timeout: f64,
    /// Sample each action from the policy's distribution with this episode seed instead of
    /// the deterministic rule (every vehicle of the episode gets the same seed; vehicle k
    /// draws from its own stream). A lockstep `agsc sitl` flight with seed s flies
    /// `agsc eval --runtime f32 --episodes N`'s stochastic episode s.
    #[arg(long)]
    sample_seed: Option<u64>,
}

// `agsc bench env`.
#[derive(clap::Args, Debug)]
struct BenchEnvArgs {
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Steps per thread to time.
    #[arg(long, default_value_t = 200_000)]
    steps: u64,
    /// Worker threads for the parallel measurement (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Environments per thread in the parallel measurement, stepped round-robin.
    #[arg(long, default_value_t = 16)]
    envs_per_thread: usize,
    /// Accept --threads above the number of cores.
    #[arg(long)]
    allow_threads_above_cores: bool,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

// `agsc bench train`.
#[derive(clap::Args, Debug)]
struct BenchTrainArgs {
    /// Campus dataset.
    #[arg(long, value_enum, default_value_t = CampusOpt::Purdue)]
    campus: CampusOpt,
    /// Algorithm.
    #[arg(long, value_enum, default_value_t = AlgoOpt::HiMadrl)]
    algo: AlgoOpt,
    /// Updates to time, after one warm-up update (default 3). e-divert: iterations
    /// (one round of the workers plus its updates) after the buffers reach
    /// learning_starts (default 100).
    #[arg(long)]
    updates: Option<u64>,
    /// Parallel environments (default 32; e-divert: actor workers, default 5).
    #[arg(long)]
    envs: Option<usize>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
enum AlgoOpt {
    HiMadrl,
    HiMadrlCopo,
    Ippo,
    IppoEoi,
    IppoHcopo,
    Mappo,
    /// Baseline: uniform random actions (no training; `agsc eval --algo random`).
    Random,
    /// Baseline: GA tours per vehicle (no training; `agsc eval --algo shortest-path`).
    ShortestPath,
    /// Baseline: e-Divert (MADDPG + LSTM + PER + Ape-X workers; `agsc train --algo e-divert`).
    #[value(name = "e-divert")]
    EDivert,
}

impl AlgoOpt {
    /// The learner preset, or a refusal naming the command that applies.
    fn algo(self) -> Result<Algo> {
        Ok(match self {
            AlgoOpt::HiMadrl => Algo::HiMadrl,
            AlgoOpt::HiMadrlCopo => Algo::HiMadrlCopo,
            AlgoOpt::Ippo => Algo::Ippo,
            AlgoOpt::IppoEoi => Algo::IppoEoi,
            AlgoOpt::IppoHcopo => Algo::IppoHcopo,
            AlgoOpt::Mappo => Algo::Mappo,
            AlgoOpt::EDivert => anyhow::bail!(
                "--algo e-divert is not a PPO learner (it trains through its own trainer)"
            ),
            AlgoOpt::Random | AlgoOpt::ShortestPath => {
                let b = self.baseline().map_or("?", |b| b.name());
                anyhow::bail!(
                    "--algo {b} is a baseline that does not train: evaluate it with \
                     `agsc eval --algo {b} --campus <campus>`"
                )
            }
        })
    }

    /// The baseline, if this is one.
    fn baseline(self) -> Option<agsc_train::baselines::Baseline> {
        use agsc_train::baselines::Baseline;
        match self {
            AlgoOpt::Random => Some(Baseline::Random),
            AlgoOpt::ShortestPath => Some(Baseline::ShortestPath),
            _ => None,
        }
    }
}

impl CampusOpt {
    fn name(self) -> &'static str {
        match self {
            CampusOpt::Purdue => "purdue",
            CampusOpt::Ncsu => "ncsu",
        }
    }
}

#[derive(clap::Args, Debug, Clone)]
struct SitlOpts {
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// UDP port the server binds for uav1's offboard link; vehicle k (0-based agent index,
    /// k = 0 for uav1) binds 127.0.0.1:(udp-base + k), PX4 SITL's 14580 + instance. 0 picks
    /// ephemeral ports (printed on stderr). A client may send first to it (`udpout:`).
    #[arg(long, default_value_t = 14580)]
    udp_base: u16,
    /// Vehicle k also sends first to 127.0.0.1:(offboard-base + k), where MAVSDK's
    /// `udp://:14540` (or `agsc fly --connect udpin:127.0.0.1:14540`) listens, like PX4 SITL.
    /// 0: off.
    #[arg(long, default_value_t = 14540)]
    offboard_base: u16,
    /// Every vehicle also sends first to 127.0.0.1:GCS_PORT (QGroundControl's listener) from a
    /// socket of its own, carrying only that vehicle. 0: off.
    #[arg(long, default_value_t = 14550)]
    gcs_port: u16,
    /// TCP listener ports on 127.0.0.1, one per vehicle in agent order (e.g. for QEMU's
    /// `-serial tcp:127.0.0.1:PORT`).
    #[arg(long, num_args = 1..)]
    tcp: Vec<u16>,
    /// Simulated seconds per wall-clock second (clock mode): a slot lasts tau/speedup seconds.
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    /// Advance when every vehicle's setpoint for the current slot has arrived (speedup is not used).
    #[arg(long)]
    lockstep: bool,
    /// Lockstep: wall-clock seconds to wait for a slot's setpoints before the missing vehicles
    /// hover / stay.
    #[arg(long, default_value_t = 30.0)]
    slot_timeout: f64,
    /// Episodes to run; the printed metrics are their means.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Print exactly one JSON object on stdout (the keys of `agsc replay --json`).
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug, Clone)]
struct ScenarioOpts {
    /// Campus dataset.
    #[arg(long, value_enum, default_value_t = CampusOpt::Purdue)]
    campus: CampusOpt,
    /// Rule set: `reference` (the authors' code, default) or `paper` (the paper's equations).
    #[arg(long, value_enum, default_value_t = ProfileOpt::Reference)]
    profile: ProfileOpt,
    /// Read the campus files from this directory instead of the built-in copy of `data/<campus>`.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    #[command(flatten)]
    overrides: ScenarioOverrides,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
enum CampusOpt {
    Purdue,
    Ncsu,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum FormatOpt {
    F32,
    Int8,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
enum ProfileOpt {
    Reference,
    Paper,
}

impl ScenarioOpts {
    fn campus(&self) -> Campus {
        match self.campus {
            CampusOpt::Purdue => Campus::Purdue,
            CampusOpt::Ncsu => Campus::Ncsu,
        }
    }
    fn profile(&self) -> Profile {
        match self.profile {
            ProfileOpt::Reference => Profile::Reference,
            ProfileOpt::Paper => Profile::Paper,
        }
    }
    fn env(&self) -> Result<agsc_train::sim::Env> {
        Ok(load_env_with(
            self.campus(),
            self.profile(),
            self.data_dir.as_deref(),
            &self.overrides,
        )?)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    }
}

/// Runs the parsed command's handler.
fn dispatch(cli: Cli) -> Result<()> {
    // A bad AGSC_KERNELS is an error here rather than a panic inside the first kernel.
    agsc_train::learn::kernels::init_from_env()
        .map_err(|e| anyhow::anyhow!("AGSC_KERNELS: {e}"))?;
    match cli.command {
        Command::Info(a) => commands::info(a),
        Command::Replay(a) => commands::replay(a),
        Command::Train(a) => commands::train(a),
        Command::Eval(a) => commands::eval(a),
        Command::Sitl(o) => commands::sitl(o),
        Command::Export(a) => commands::export(a),
        Command::Fly(a) => commands::fly(a),
        Command::Study { cmd } => Ok(agsc_train::experiments::cli::study(cmd)?),
        Command::Plot { cmd } => Ok(agsc_train::experiments::cli::plot(cmd)?),
        Command::Bench {
            what: BenchWhat::Env(a),
        } => commands::bench_env(a),
        Command::Bench {
            what: BenchWhat::Train(a),
        } => commands::bench_train(a),
    }
}

/// The error and its causes, each printed once: a cause whose text an outer message already
/// quotes (`{path}: {source}`) is not repeated.
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let s = cause.to_string();
        if !msg.contains(&s) {
            if !msg.is_empty() {
                msg.push_str(": ");
            }
            msg.push_str(&s);
        }
    }
    msg
}
