//! The handlers of the `agsc` commands: one function per command, taking the command's parsed
//! arguments (the structs in `main.rs`). A handler checks what only the command line can get
//! wrong, calls the library, and prints; the work itself is in `agsc_train`.
//!
//! | command | handler | library |
//! |---|---|---|
//! | `agsc info` | [`info`](info()) | `scenario::summary` |
//! | `agsc replay` | [`replay`](replay()) | `sim::replay` |
//! | `agsc train` | [`train`](train()) | `learn::train::train_command`, e-Divert's `train_command` |
//! | `agsc eval` | [`eval`](eval()) | `learn::eval` (trainer runtime), `onboard` (f32 / int8), `baselines` |
//! | `agsc export` | [`export`](export()) | `run::load`, `export::export_run` |
//! | `agsc fly` | [`fly`](fly()) | `agsc_infer::agent` |
//! | `agsc sitl` | [`sitl`](sitl()) | `sitl` |
//! | `agsc bench env` / `train` | [`bench_env`](bench_env()) / [`bench_train`](bench_train()) | `bench`, `learn::train::bench_train` |
//!
//! `agsc study` and `agsc plot` are dispatched to `experiments::cli` directly.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};

use agsc_core::blob::Precision;
use agsc_core::Campus;
use agsc_train::baselines::edivert;
use agsc_train::learn::config::TrainConfig;
use agsc_train::learn::rollout::DetRule;
use agsc_train::learn::{eval, train};
use agsc_train::run::Which;
use agsc_train::sim::replay;
use agsc_train::{bench, sitl};

use crate::{
    AlgoOpt, BenchEnvArgs, BenchTrainArgs, CampusOpt, EvalArgs, ExportArgs, FlyArgs, FormatOpt,
    InfoArgs, ReplayArgs, SitlOpts, TrainArgs,
};

/// `agsc info`: the scenario summary of a campus.
pub(crate) fn info(a: InfoArgs) -> Result<()> {
    let env = a.scenario.env()?;
    let summary = agsc_train::scenario::summary(&env);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", agsc_train::scenario::summary_text(&summary));
    }
    Ok(())
}

/// `agsc replay`: replays an action file and prints the final metrics.
pub(crate) fn replay(a: ReplayArgs) -> Result<()> {
    let ReplayArgs {
        scenario,
        actions,
        json,
    } = a;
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
    Ok(())
}

/// `agsc train`: a fresh or resumed run of a learner, or of e-Divert.
pub(crate) fn train(a: TrainArgs) -> Result<()> {
    let TrainArgs {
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
    } = a;
    let edivert = edivert::wants_edivert(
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
        edivert::trainer::train_command(&req)?
    } else {
        train::train_command(&req)?
    };
    eprintln!("run directory: {}", dir.display());
    Ok(())
}

/// `agsc eval`: a trained run ([`eval_run`]) or, with `--algo`, a baseline
/// ([`eval_baseline`]).
pub(crate) fn eval(a: EvalArgs) -> Result<()> {
    if a.sample_seed.is_some() && a.runtime == Runtime::Trainer {
        anyhow::bail!("--sample-seed needs --runtime f32 or int8 (the onboard sampler)");
    }
    if a.det_rule != DetRule::CircularMean && (a.runtime != Runtime::Trainer || a.run.is_none()) {
        anyhow::bail!(
            "--det-rule needs --run DIR and --runtime trainer: the onboard runtime flies the \
             rule its blob states, and the baselines have no policy to summarise"
        );
    }
    match (&a.run, a.algo) {
        (Some(run), _) => eval_run(run, &a),
        (None, Some(AlgoOpt::EDivert)) => anyhow::bail!(
            "--algo e-divert trains: evaluate its run directory with `agsc eval --run DIR`"
        ),
        (None, Some(algo)) => eval_baseline(algo, a),
        (None, None) => anyhow::bail!("--run DIR or --algo BASELINE is required"),
    }
}

/// `agsc eval --algo random|shortest-path --campus C`.
fn eval_baseline(algo: AlgoOpt, a: EvalArgs) -> Result<()> {
    let Some(baseline) = algo.baseline() else {
        anyhow::bail!(
            "--algo {}: a learner is evaluated from its run directory: \
             `agsc eval --run DIR`",
            algo.algo()?.name()
        );
    };
    if a.runtime != Runtime::Trainer {
        anyhow::bail!("--runtime applies to trained runs, not to --algo");
    }
    let campus = match a.campus.context("--algo needs --campus")? {
        CampusOpt::Purdue => Campus::Purdue,
        CampusOpt::Ncsu => Campus::Ncsu,
    };
    let r = agsc_train::baselines::eval_baseline(&agsc_train::baselines::BaselineRequest {
        algo: baseline,
        campus,
        episodes: a.episodes,
        config: a.config,
        save_actions: a.save_actions,
        scenario: a.scenario,
    })?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print_eval(&r.eval);
        if let Some(s) = r.plan_seconds {
            println!("plan    {s:.3} s (GA seed 0)");
        }
    }
    Ok(())
}

/// `agsc eval --run DIR`: the trainer's networks (a learner's run or an e-Divert run), or the
/// onboard runtime on the run's exported blobs. Each path reads the run and parses its campus
/// once.
fn eval_run(run: &Path, a: &EvalArgs) -> Result<()> {
    let save_actions = a.save_actions.as_deref();
    let policy = chosen_policy(run, a.policy);
    let edivert = edivert::trainer::is_run_dir(run)?;
    let r = match a.runtime {
        Runtime::Trainer if edivert => {
            if a.det_rule != DetRule::CircularMean {
                anyhow::bail!(
                    "{}: --det-rule summarises Beta policies; e-Divert's actors are deterministic",
                    run.display()
                );
            }
            if !a.scenario.is_empty() {
                anyhow::bail!(
                    "{}: scenario flags are not supported for e-Divert runs; an e-Divert \
                     run is evaluated on the scenario it was trained on",
                    run.display()
                );
            }
            edivert::eval::eval_run_dir(run, policy, a.episodes, save_actions)?
        }
        _ if edivert => anyhow::bail!(
            "{}: e-Divert actors have an LSTM, which the onboard runtime and the policy \
             blobs do not support; use --runtime trainer",
            run.display()
        ),
        Runtime::Trainer => eval::eval_run_dir_with(
            run,
            policy,
            a.episodes,
            save_actions,
            &a.scenario,
            a.det_rule,
        )?,
        onboard => {
            if !a.scenario.is_empty() {
                anyhow::bail!(
                    "scenario overrides need --runtime trainer (the blobs fly the run's scenario)"
                );
            }
            let precision = if onboard == Runtime::F32 {
                Precision::F32
            } else {
                Precision::Int8
            };
            agsc_train::onboard::eval_onboard(
                run,
                policy,
                precision,
                a.episodes,
                a.sample_seed,
                save_actions,
            )?
        }
    };
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print_eval(&r);
    }
    Ok(())
}

/// The text report of `agsc eval`.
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

/// The actors `--policy` names, or without it [`Which::preferred`] for the run, said on stderr
/// so that the user knows which file flies.
fn chosen_policy(run: &Path, policy: Option<Which>) -> Which {
    policy.unwrap_or_else(|| {
        let which = Which::preferred(run);
        eprintln!(
            "actors: {} (no --policy given: the validated actors when the run has them, else \
             the final ones)",
            run.join(which.file_name()).display()
        );
        which
    })
}

/// `agsc export`: a run's actors as policy blobs, one file per agent.
pub(crate) fn export(a: ExportArgs) -> Result<()> {
    let ExportArgs {
        run,
        policy,
        agent,
        format,
        out,
    } = a;
    if edivert::trainer::is_run_dir(&run)? {
        anyhow::bail!(
            "{}: an e-Divert run cannot be exported: its actors have an LSTM, which the \
             policy blob format does not describe",
            run.display()
        );
    }
    let which = if agent == "all" {
        None
    } else {
        Some(agent.parse::<usize>().with_context(|| {
            format!("--agent {agent}: expected an agent index (0, 1, …) or `all`")
        })?)
    };
    let (precision, ext) = match format {
        FormatOpt::F32 => (Precision::F32, "f32"),
        FormatOpt::Int8 => (Precision::Int8, "int8"),
    };
    let loaded = agsc_train::run::load(&run, chosen_policy(&run, policy))?;
    let blobs = agsc_train::export::export_run(&loaded, which, precision)?;
    let write = |path: &Path, bytes: &[u8]| -> Result<()> {
        agsc_train::atomic::write(path, bytes)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {} ({} bytes)", path.display(), bytes.len());
        Ok(())
    };
    if which.is_some() {
        write(&out, &blobs[0].bytes)?;
    } else {
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        for b in &blobs {
            write(&out.join(format!("{}.{ext}.blob", b.name)), &b.bytes)?;
        }
    }
    Ok(())
}

/// `agsc fly`: one vehicle flown by a policy blob over MAVLink/UDP.
pub(crate) fn fly(a: FlyArgs) -> Result<()> {
    use agsc_infer::agent::{udp, Agent, AgentConfig};
    let FlyArgs {
        policy,
        connect,
        slots,
        timeout,
        sample_seed,
    } = a;
    let idle = Duration::try_from_secs_f64(timeout)
        .ok()
        .filter(|t| !t.is_zero())
        .with_context(|| format!("--timeout {timeout} is not a positive duration"))?;
    let bytes = std::fs::read(&policy).with_context(|| format!("reading {}", policy.display()))?;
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
        udp::UdpLink::connect(&connect).with_context(|| format!("connecting {connect}"))?;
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

/// `agsc sitl`: the simulator as MAVLink vehicles.
pub(crate) fn sitl(o: SitlOpts) -> Result<()> {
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

/// `agsc bench train`: training throughput of a learner or of e-Divert.
pub(crate) fn bench_train(a: BenchTrainArgs) -> Result<()> {
    let BenchTrainArgs {
        campus,
        algo,
        updates,
        envs,
        threads,
        json,
    } = a;
    let b = if let AlgoOpt::EDivert = algo {
        use edivert::{config::EDivertConfig, trainer};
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
    Ok(())
}

/// `agsc bench env`: environment steps per second, one thread and many.
pub(crate) fn bench_env(a: BenchEnvArgs) -> Result<()> {
    let BenchEnvArgs {
        scenario,
        steps,
        threads,
        envs_per_thread,
        allow_threads_above_cores,
        json,
    } = a;
    let threads = threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    bench::check_counts(threads, envs_per_thread, allow_threads_above_cores)?;
    let env = scenario.env()?;
    let single =
        bench::env_steps_per_second(&env, steps, 1, 1).context("single-thread measurement")?;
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
    Ok(())
}

/// Which implementation flies the actors in `agsc eval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Runtime {
    /// The trainer's networks (its fused MLP); stochastic episodes drawn on the trainer's
    /// evaluation streams (ChaCha8, one per episode) with the shared samplers.
    Trainer,
    /// The onboard runtime (`agsc-infer`) on f32 policy blobs, as `agsc export --format f32`;
    /// stochastic episodes drawn by the onboard sampler with seeds 0, 1, … (what the vehicles
    /// fly with `--sample-seed`).
    F32,
    /// The onboard runtime on int8 policy blobs, as `agsc export --format int8`.
    Int8,
}
