//! `agsc` — the command line of the agsc trainer and simulator.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use agsc_core::{Campus, Profile};
use agsc_train::bench;
use agsc_train::learn::config::{Algo, TrainConfig};
use agsc_train::learn::{eval, train};
use agsc_train::run::Which;
use agsc_train::scenario::{load_env_with, ScenarioOverrides};
use agsc_train::sim::replay;
use agsc_train::sitl;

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
    Info {
        #[command(flatten)]
        scenario: ScenarioOpts,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Replay an action file and print the final metrics.
    Replay {
        #[command(flatten)]
        scenario: ScenarioOpts,
        /// Action file (header `t,uav1_heading,uav1_speed,…,ugv1_choice,…`).
        #[arg(long)]
        actions: PathBuf,
        /// Print exactly one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Train a policy (writes config.toml, log.jsonl and checkpoint.bin into the run directory).
    Train {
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
    },
    /// Evaluate a trained run (or a baseline): one deterministic episode plus N stochastic ones.
    Eval {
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
        /// Which actors: the final ones (final-policy.bin), the best training episode's
        /// (best-policy.bin, the reference's "best model") or the latest checkpoint's.
        #[arg(long, value_enum, default_value_t = Which::Final)]
        policy: Which,
        /// Who flies the episodes: the trainer's networks, or the onboard runtime on the f32 /
        /// int8 blobs `agsc export` writes — then stochastic episode s is drawn by the onboard
        /// sampler with seed s, as `agsc fly --sample-seed s` and the firmware draw.
        #[arg(long, value_enum, default_value_t = eval::Runtime::Trainer)]
        runtime: eval::Runtime,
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
        /// Evaluate in a changed scenario: on top of the run's (the vehicle counts must stay),
        /// or, with --algo, the scenario the baseline plans and flies in (any vehicle counts).
        #[command(flatten)]
        scenario: ScenarioOverrides,
    },
    /// Run the simulator as MAVLink vehicles (SITL) for onboard agents; see docs/mavlink.md.
    Sitl(SitlOpts),
    /// Export a trained run's actors as policy blobs for the vehicles (docs/policy-format.md).
    Export {
        /// Run directory (from `agsc train`, or a results directory with a policy file).
        #[arg(long)]
        run: PathBuf,
        /// Which actors (as for `agsc eval`).
        #[arg(long, value_enum, default_value_t = Which::Final)]
        policy: Which,
        /// Agent index (0-based, agent order uav1..uavU, ugv1..ugvG) or `all`.
        #[arg(long, default_value = "all")]
        agent: String,
        /// Weight format.
        #[arg(long, value_enum, default_value_t = FormatOpt::Int8)]
        format: FormatOpt,
        /// Output file (one agent) or directory (`all`: writes `<name>.<format>.blob` there).
        #[arg(long)]
        out: PathBuf,
    },
    /// Fly one vehicle with a policy blob over MAVLink/UDP (companion-computer mode).
    Fly {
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
    },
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
    Env {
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
    },
    /// Training throughput: transitions per second of rollout + update, and the projected
    /// time of a 1M-transition run.
    Train {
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
    },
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
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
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

fn export(
    run: &std::path::Path,
    policy: Which,
    agent: &str,
    format: FormatOpt,
    out: &std::path::Path,
) -> Result<()> {
    let which = if agent == "all" {
        None
    } else {
        Some(agent.parse::<usize>().with_context(|| {
            format!("--agent {agent}: expected an agent index (0, 1, …) or `all`")
        })?)
    };
    let (precision, ext) = match format {
        FormatOpt::F32 => (agsc_core::blob::Precision::F32, "f32"),
        FormatOpt::Int8 => (agsc_core::blob::Precision::Int8, "int8"),
    };
    let loaded = agsc_train::run::load(run, policy)?;
    let blobs = agsc_train::export::export_run(&loaded, which, precision)?;
    let write = |path: &std::path::Path, bytes: &[u8]| -> Result<()> {
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {} ({} bytes)", path.display(), bytes.len());
        Ok(())
    };
    if which.is_some() {
        write(out, &blobs[0].bytes)?;
    } else {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        for b in &blobs {
            write(&out.join(format!("{}.{ext}.blob", b.name)), &b.bytes)?;
        }
    }
    Ok(())
}

fn fly(
    policy: &std::path::Path,
    connect: &str,
    slots: Option<u32>,
    timeout: f64,
    sample_seed: Option<u64>,
) -> Result<()> {
    use agsc_infer::agent::{udp, Agent, AgentConfig};
    let idle = Duration::try_from_secs_f64(timeout)
        .ok()
        .filter(|t| !t.is_zero())
        .with_context(|| format!("--timeout {timeout} is not a positive duration"))?;
    let bytes = std::fs::read(policy).with_context(|| format!("reading {}", policy.display()))?;
    let p = agsc_infer::Policy::from_bytes(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: not a valid policy blob: {e}", policy.display()))?;
    let config = AgentConfig {
        rule: match sample_seed {
            Some(seed) => agsc_infer::ActionRule::Sampled { seed },
            None => agsc_infer::ActionRule::Deterministic,
        },
        ..AgentConfig::for_blob(p.blob())
    };
    let slots = slots.unwrap_or(100);
    if slots == 0 {
        eprintln!("--slots 0: nothing to fly, no setpoint sent");
        return Ok(());
    }
    let mut agent: agsc_infer::agent::DefaultAgent<'_> =
        Agent::new(p, config).map_err(|e| anyhow::anyhow!("{}: {e:?}", policy.display()))?;
    let mut link =
        udp::UdpLink::connect(connect).with_context(|| format!("connecting {connect}"))?;
    eprintln!(
        "flying agent {} over {connect}, {:?}",
        agent.system_id(),
        config.rule
    );
    let mut decided = 0u32;
    udp::fly(&mut agent, &mut link, idle, |d| {
        decided += 1;
        eprintln!("slot {:>6} ms: {:?}", d.slot_ms, d.action);
        decided < slots
    })
    .with_context(|| format!("MAVLink link {connect}"))?;
    let st = agent.stats();
    eprintln!("done: {decided} decisions, stats {st:?}");
    Ok(())
}

fn sitl(o: SitlOpts) -> Result<()> {
    let mut env = o.scenario.env()?;
    let mode = if o.lockstep {
        let t = Duration::try_from_secs_f64(o.slot_timeout)
            .ok()
            .filter(|t| !t.is_zero())
            .with_context(|| {
                format!(
                    "--slot-timeout {} is not a positive duration",
                    o.slot_timeout
                )
            })?;
        sitl::Mode::Lockstep { slot_timeout: t }
    } else {
        sitl::Mode::Clock { speedup: o.speedup }
    };
    let config = sitl::SitlConfig {
        udp_base: o.udp_base,
        offboard_base: (o.offboard_base != 0).then_some(o.offboard_base),
        gcs_port: (o.gcs_port != 0).then_some(o.gcs_port),
        tcp_ports: o.tcp,
        mode,
        episodes: o.episodes,
    };
    let server = sitl::Server::bind(config, &env).context("starting the SITL server")?;
    let report = server.run(&mut env)?;
    let mean = report.mean().context("no episode ran")?;
    if o.json {
        println!("{}", sitl::outcome_json(env.scenario(), &mean));
    } else {
        print!("{}", sitl::outcome_text(env.scenario(), &mean));
    }
    Ok(())
}

fn print_eval(r: &eval::EvalReport) {
    println!("campus  {}", r.campus);
    println!("deterministic episode:");
    println!("psi     {:.10}  (data collection ratio)", r.psi);
    println!("sigma   {:.10}  (data loss ratio)", r.sigma);
    println!("xi      {:.10}  (energy consumption ratio)", r.xi);
    println!("kappa   {:.10}  (fairness)", r.kappa);
    println!("lambda  {:.10}  (efficiency)", r.lambda);
    if let (Some(m), s) = (r.lambda_mean, r.lambda_std) {
        println!(
            "{} stochastic episodes: lambda mean {m:.6}, std {}",
            r.episodes,
            s.map_or("-".to_string(), |s| format!("{s:.6}"))
        );
    }
}

fn run(cli: Cli) -> Result<()> {
    // A bad AGSC_KERNELS is an error here rather than a panic inside the first kernel.
    agsc_train::learn::kernels::init_from_env()
        .map_err(|e| anyhow::anyhow!("AGSC_KERNELS: {e}"))?;
    match cli.command {
        Command::Info { scenario, json } => {
            let env = scenario.env()?;
            let summary = agsc_train::scenario::summary(&env);
            if json {
                println!("{}", serde_json::to_string_pretty(&summary)?);
            } else {
                print!("{}", agsc_train::scenario::summary_text(&summary));
            }
        }
        Command::Replay {
            scenario,
            actions,
            json,
        } => {
            let mut env = scenario.env()?;
            let sc = *env.scenario();
            let file = replay::read_action_file(&actions, sc.num_uav, sc.num_ugv, sc.num_slots)?;
            let out = replay::replay(&mut env, &file, &actions)?;
            let m = out.metrics;
            if json {
                let obj = serde_json::json!({
                    "campus": sc.campus.name(),
                    "psi": m.psi,
                    "sigma": m.sigma,
                    "xi": m.xi,
                    "kappa": m.kappa,
                    "lambda": m.lambda,
                    "returns": out.returns,
                });
                println!("{obj}");
            } else {
                println!(
                    "campus  {} ({} profile)",
                    sc.campus.name(),
                    sc.profile.name()
                );
                println!("actions {}", actions.display());
                println!("psi     {:.10}  (data collection ratio)", m.psi);
                println!("sigma   {:.10}  (data loss ratio)", m.sigma);
                println!("xi      {:.10}  (energy consumption ratio)", m.xi);
                println!("kappa   {:.10}  (fairness)", m.kappa);
                println!("lambda  {:.10}  (efficiency)", m.lambda);
                let names = agsc_train::scenario::agent_names(&sc);
                for (n, r) in names.iter().zip(&out.returns) {
                    println!("return  {n:<6} {r:.10}");
                }
            }
        }
        Command::Train {
            campus,
            algo,
            steps,
            seed,
            envs,
            out,
            config,
            resume,
            quiet,
            scenario,
        } => {
            let edivert = agsc_train::baselines::edivert::wants_edivert(
                matches!(algo, Some(AlgoOpt::EDivert)),
                algo.is_some(),
                config.as_deref(),
                resume.as_deref(),
            )?;
            let req = train::TrainRequest {
                campus: campus.map(|c| c.name().to_string()),
                algo: if edivert {
                    None
                } else {
                    algo.map(AlgoOpt::algo).transpose()?
                },
                steps,
                seed,
                envs,
                out,
                config,
                resume,
                progress: !quiet,
                scenario,
            };
            let dir = if edivert {
                agsc_train::baselines::edivert::trainer::train_command(&req)?
            } else {
                train::train_command(&req)?
            };
            eprintln!("run directory: {}", dir.display());
        }
        Command::Eval {
            run,
            algo,
            campus,
            config,
            policy,
            runtime,
            episodes,
            sample_seed,
            json,
            save_actions,
            scenario,
        } => {
            if sample_seed.is_some() && runtime == eval::Runtime::Trainer {
                anyhow::bail!("--sample-seed needs --runtime f32 or int8 (the onboard sampler)");
            }
            let run = match (run, algo) {
                (Some(run), _) => run,
                (None, Some(AlgoOpt::EDivert)) => anyhow::bail!(
                    "--algo e-divert trains: evaluate its run directory with `agsc eval --run DIR`"
                ),
                (None, Some(algo)) => {
                    let Some(baseline) = algo.baseline() else {
                        anyhow::bail!(
                            "--algo {}: a learner is evaluated from its run directory: \
                             `agsc eval --run DIR`",
                            algo.algo()?.name()
                        );
                    };
                    if runtime != eval::Runtime::Trainer {
                        anyhow::bail!("--runtime applies to trained runs, not to --algo");
                    }
                    let campus = match campus.context("--algo needs --campus")? {
                        CampusOpt::Purdue => Campus::Purdue,
                        CampusOpt::Ncsu => Campus::Ncsu,
                    };
                    let r = agsc_train::baselines::eval_baseline(
                        &agsc_train::baselines::BaselineRequest {
                            algo: baseline,
                            campus,
                            episodes,
                            config,
                            save_actions,
                            scenario,
                        },
                    )?;
                    if json {
                        println!("{}", serde_json::to_string(&r)?);
                    } else {
                        print_eval(&r.eval);
                        if let Some(s) = r.plan_seconds {
                            println!("plan    {s:.3} s (GA seed 0)");
                        }
                    }
                    return Ok(());
                }
                (None, None) => anyhow::bail!("--run DIR or --algo BASELINE is required"),
            };
            let edivert = agsc_train::baselines::edivert::trainer::is_run_dir(&run)?;
            let r = match runtime {
                eval::Runtime::Trainer if edivert => {
                    if !scenario.is_empty() {
                        anyhow::bail!(
                            "{}: scenario flags are not supported for e-Divert runs; an e-Divert \
                             run is evaluated on the scenario it was trained on",
                            run.display()
                        );
                    }
                    agsc_train::baselines::edivert::eval::eval_run_dir(
                        &run,
                        policy,
                        episodes,
                        save_actions.as_deref(),
                    )?
                }
                _ if edivert => anyhow::bail!(
                    "{}: e-Divert actors have an LSTM, which the onboard runtime and the policy \
                     blobs do not support; use --runtime trainer",
                    run.display()
                ),
                eval::Runtime::Trainer => eval::eval_run_dir_with(
                    &run,
                    policy,
                    episodes,
                    save_actions.as_deref(),
                    &scenario,
                )?,
                onboard => {
                    if !scenario.is_empty() {
                        anyhow::bail!("scenario overrides need --runtime trainer (the blobs fly the run's scenario)");
                    }
                    let precision = if onboard == eval::Runtime::F32 {
                        agsc_core::blob::Precision::F32
                    } else {
                        agsc_core::blob::Precision::Int8
                    };
                    agsc_train::onboard::eval_onboard(
                        &run,
                        policy,
                        precision,
                        episodes,
                        sample_seed,
                        save_actions.as_deref(),
                    )?
                }
            };
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print_eval(&r);
            }
        }
        Command::Bench {
            what:
                BenchWhat::Train {
                    campus,
                    algo,
                    updates,
                    envs,
                    threads,
                    json,
                },
        } => {
            let b = if let AlgoOpt::EDivert = algo {
                use agsc_train::baselines::edivert::{config::EDivertConfig, trainer};
                let d = EDivertConfig::default();
                let cfg = EDivertConfig {
                    campus: campus.name().to_string(),
                    workers: envs.unwrap_or(d.workers),
                    threads: threads.unwrap_or(0),
                    ..d
                };
                let env = trainer::template_env(&cfg)?;
                trainer::bench(cfg, &env, updates.unwrap_or(100))?
            } else {
                let cfg = TrainConfig {
                    campus: campus.name().to_string(),
                    algo: algo.algo()?,
                    envs: envs.unwrap_or(32),
                    threads: threads.unwrap_or(0),
                    ..TrainConfig::default()
                };
                let env = agsc_train::run::template_env(&cfg)?;
                train::bench_train(cfg, &env, updates.unwrap_or(3))?
            };
            let cfg_name = match algo {
                AlgoOpt::EDivert => "e-divert",
                other => other.algo()?.name(),
            };
            if json {
                println!("{}", serde_json::to_string(&b)?);
            } else {
                println!(
                    "{} on {}: {} updates ({} transitions): rollout {:.2} s, update {:.2} s",
                    cfg_name,
                    campus.name(),
                    b.updates,
                    b.transitions,
                    b.rollout_s,
                    b.update_s
                );
                println!("{:.0} transitions/s", b.transitions_per_s);
                println!("projected 1M transitions: {:.1} min", b.projected_1m_min);
                if let Some(c) = b.cpu_s {
                    println!(
                        "CPU time {c:.2} s ({:.2} cores busy on average)",
                        c / (b.rollout_s + b.update_s)
                    );
                }
            }
        }
        Command::Sitl(opts) => sitl(opts)?,
        Command::Study { cmd } => agsc_train::experiments::cli::study(cmd)?,
        Command::Plot { cmd } => agsc_train::experiments::cli::plot(cmd)?,
        Command::Export {
            run,
            policy,
            agent,
            format,
            out,
        } => {
            if agsc_train::baselines::edivert::trainer::is_run_dir(&run)? {
                anyhow::bail!(
                    "{}: an e-Divert run cannot be exported: its actors have an LSTM, which the \
                     policy blob format does not describe",
                    run.display()
                );
            }
            export(&run, policy, &agent, format, &out)?
        }
        Command::Fly {
            policy,
            connect,
            slots,
            timeout,
            sample_seed,
        } => fly(&policy, &connect, slots, timeout, sample_seed)?,
        Command::Bench {
            what:
                BenchWhat::Env {
                    scenario,
                    steps,
                    threads,
                    envs_per_thread,
                    allow_threads_above_cores,
                    json,
                },
        } => {
            let threads = threads.unwrap_or_else(|| {
                std::thread::available_parallelism()
                    .map(|n| n.get())
                    .unwrap_or(1)
            });
            bench::check_counts(threads, envs_per_thread, allow_threads_above_cores)?;
            let env = scenario.env()?;
            let single = bench::env_steps_per_second(&env, steps, 1, 1)
                .context("single-thread measurement")?;
            let multi = bench::env_steps_per_second(&env, steps, threads, envs_per_thread)
                .context("multi-thread measurement")?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({
                        "campus": env.scenario().campus.name(),
                        "steps_per_thread": steps,
                        "single_thread_steps_per_s": single.steps_per_second,
                        "threads": threads,
                        "envs_per_thread": envs_per_thread,
                        "multi_thread_steps_per_s": multi.steps_per_second,
                    })
                );
            } else {
                println!(
                    "campus {}: {} steps per thread, random valid actions",
                    env.scenario().campus.name(),
                    steps
                );
                println!(
                    "1 thread:   {:>12.0} steps/s ({:.3} s)",
                    single.steps_per_second, single.seconds
                );
                println!(
                    "{threads} threads x {envs_per_thread} envs: {:>12.0} steps/s ({:.3} s)",
                    multi.steps_per_second, multi.seconds
                );
            }
        }
    }
    Ok(())
}
