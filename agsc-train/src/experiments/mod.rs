//! Studies: many runs (methods × campuses × scenario overrides × seeds) planned from one TOML
//! file, run on this machine or as a Slurm array, evaluated with one protocol, and aggregated
//! into statistics, tables and plots.
//!
//! | module | contents |
//! |---|---|
//! | [`study`] | study files, `agsc study plan / run / local / slurm / collect` |
//! | [`compare`] | `agsc study compare`: one method of a study against one of another study |
//! | [`stats`] | mean ± std, IQM, stratified-bootstrap confidence intervals, probability of improvement, sample-efficiency curves; marl-eval JSON, CSV and Markdown output |
//! | [`plots`] | learning curves, sweep figures, trajectory maps, LCF angles (SVG and PNG) |
//!
//! A study directory (from `agsc study plan FILE --out DIR`) holds:
//!
//! ```text
//! DIR/study.toml          the study file as planned
//! DIR/jobs.jsonl          one line per run: index, campus, method, seed, overrides, run dir, config
//! DIR/runs/<method>/<campus>/<scenario>/s<seed>/   a run directory of `agsc train` + eval.json
//! DIR/logs/               per-job logs of `study local` and Slurm
//! DIR/results/            what `study collect` writes: summary.json (marl-eval layout),
//!                         cells.csv, curves.csv, table.md, plots/
//! ```
//!
//! Every step is idempotent: a finished job is skipped, an interrupted one resumes from its
//! checkpoint, and `collect` recomputes the same numbers from the same runs (its bootstrap is
//! seeded).

pub mod compare;
pub mod plots;
pub mod stats;
pub mod study;

use std::path::PathBuf;

/// Errors of studies, statistics and plots.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A study file, job list or evaluation file is not what it should be.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong (with line and column where the parser gives them).
        message: String,
    },
    /// A study is inconsistent (unknown method, empty list, …).
    #[error("{0}")]
    Invalid(String),
    /// Training or evaluation failed.
    #[error(transparent)]
    Train(#[from] crate::learn::train::TrainError),
    /// A run directory cannot be prepared, or a run's files cannot be loaded.
    #[error(transparent)]
    Run(#[from] crate::run::RunError),
    /// A checkpoint could not be read.
    #[error(transparent)]
    Checkpoint(#[from] crate::learn::checkpoint::CheckpointError),
    /// e-Divert training or evaluation failed.
    #[error(transparent)]
    EDivert(#[from] crate::baselines::edivert::trainer::EDivertError),
    /// A job failed.
    #[error("job {index}: {message}")]
    Job {
        /// Job index.
        index: usize,
        /// What happened.
        message: String,
    },
    /// Drawing a plot failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// The drawing backend's message.
        message: String,
    },
}

/// Shorthand for I/O errors naming the path.
pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> StudyError + '_ {
    move |source| StudyError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically ([`crate::atomic::write`]), creating the parent
/// directory.
pub(crate) fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), StudyError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    crate::atomic::write(path, bytes).map_err(io_err(path))
}

/// The `agsc study` and `agsc plot` command lines (the binary's `main.rs` dispatches here).
pub mod cli {
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};

    use super::{plots, stats, study, StudyError};
    use crate::scenario::ScenarioOverrides;

    /// `agsc study …`.
    #[derive(clap::Subcommand, Debug)]
    pub enum StudyCmd {
        /// Expand a study file into a job list in DIR; print the runs and the projected compute.
        Plan {
            /// Study file (e.g. experiments/table6.toml).
            file: PathBuf,
            /// Study directory to create.
            #[arg(long)]
            out: PathBuf,
            /// Training throughput of an algorithm in transitions/s (`ALGO=X`, from
            /// `agsc bench train`), replacing the built-in measurement; repeatable.
            #[arg(long, value_name = "ALGO=X")]
            tps: Vec<String>,
        },
        /// Run one job (train or resume, then evaluate); finished jobs are skipped.
        Run {
            /// Study directory.
            dir: PathBuf,
            /// Job index (default: $SLURM_ARRAY_TASK_ID).
            #[arg(long)]
            index: Option<usize>,
            /// Trainer worker threads (0 = all cores; results do not depend on it).
            #[arg(long, default_value_t = 0)]
            threads: usize,
            /// Draw the training progress bar.
            #[arg(long)]
            progress: bool,
        },
        /// Run every unfinished job on this machine, N at a time, with a progress bar.
        Local {
            /// Study directory.
            dir: PathBuf,
            /// Jobs at once (each gets cores / N trainer threads).
            #[arg(long, default_value_t = 1)]
            jobs: usize,
            /// Order of the jobs: `index` (the plan's), or `seed` (the first seed of every
            /// method, campus and scenario, then the second, …: every comparison gets its first
            /// runs early).
            #[arg(long, value_enum, default_value_t = study::JobOrder::Index)]
            order: study::JobOrder,
        },
        /// Write a Slurm array script for the unfinished jobs (and submit it).
        Slurm {
            /// Study directory.
            dir: PathBuf,
            /// At most P array tasks at once (`--array=…%P`).
            #[arg(long)]
            max_parallel: Option<usize>,
            /// Slurm partition.
            #[arg(long)]
            partition: Option<String>,
            /// CPUs per task (also the trainer's threads).
            #[arg(long, default_value_t = 2)]
            cpus_per_task: usize,
            /// Time limit per task, Slurm syntax (e.g. 01:00:00).
            #[arg(long)]
            time: Option<String>,
            /// Include finished jobs (they exit at once).
            #[arg(long)]
            all: bool,
            /// Submit with sbatch.
            #[arg(long)]
            submit: bool,
            /// With --submit: wait until the array has finished (`sbatch --wait`).
            #[arg(long, requires = "submit")]
            wait: bool,
        },
        /// Evaluate what is missing and aggregate into DIR/results (JSON, CSV, Markdown, plots).
        Collect {
            /// Study directory.
            dir: PathBuf,
            /// Bootstrap resamples.
            #[arg(long, default_value_t = 2000)]
            bootstrap: usize,
            /// Seed of the bootstrap.
            #[arg(long, default_value_t = 0)]
            seed: u64,
        },
        /// Compare one method of a study with one of another (or the same) study: each side's
        /// λ IQM with its interval per campus, and P(X > Y) on both protocols, pooled and per
        /// campus — e.g. a setting at 2M transitions against the same setting at 1M.
        Compare {
            /// X: STUDY_DIR:METHOD (`<method>-validated` for its validated policies).
            x: String,
            /// Y: STUDY_DIR:METHOD.
            y: String,
            /// Bootstrap resamples.
            #[arg(long, default_value_t = 2000)]
            bootstrap: usize,
            /// Seed of the bootstrap.
            #[arg(long, default_value_t = 0)]
            seed: u64,
            /// Print JSON instead of Markdown.
            #[arg(long)]
            json: bool,
        },
        /// Print the state of every job.
        Status {
            /// Study directory.
            dir: PathBuf,
        },
    }

    /// `agsc plot …`.
    #[derive(clap::Subcommand, Debug)]
    pub enum PlotCmd {
        /// A trajectory map (road graph, PoIs by data left, one path per vehicle) from an
        /// action file.
        Trajectory {
            /// Campus.
            #[arg(long)]
            campus: String,
            /// Action file (from `agsc eval --save-actions` or a study's actions.csv).
            #[arg(long)]
            actions: PathBuf,
            /// Output file (.svg or .png).
            #[arg(long)]
            out: PathBuf,
            /// Title (default: the action file's name and the episode's λ).
            #[arg(long)]
            title: Option<String>,
            /// Scenario flags of the episode, applied on top of the `reference` profile (the
            /// vehicle counts and slots must match the action file).
            #[command(flatten)]
            scenario: ScenarioOverrides,
        },
        /// The LCF angles φ and θ (χ) per agent over training, from a run's log.
        Lcf {
            /// Run directory.
            #[arg(long)]
            run: PathBuf,
            /// Output file (.svg or .png).
            #[arg(long)]
            out: PathBuf,
        },
    }

    fn parse_tps(items: &[String]) -> Result<BTreeMap<String, f64>, StudyError> {
        let mut m = BTreeMap::new();
        for it in items {
            let (a, x) = it.split_once('=').ok_or_else(|| {
                StudyError::Invalid(format!("--tps {it}: expected ALGO=TRANSITIONS_PER_S"))
            })?;
            study::resolve_method(a)?;
            let v: f64 = x
                .parse()
                .ok()
                .filter(|v: &f64| *v > 0.0 && v.is_finite())
                .ok_or_else(|| StudyError::Invalid(format!("--tps {it}: not a positive number")))?;
            m.insert(a.to_string(), v);
        }
        Ok(m)
    }

    fn index_from_env(index: Option<usize>) -> Result<usize, StudyError> {
        if let Some(i) = index {
            return Ok(i);
        }
        let v = std::env::var("SLURM_ARRAY_TASK_ID").map_err(|_| {
            StudyError::Invalid("--index not given and SLURM_ARRAY_TASK_ID is not set".into())
        })?;
        v.trim().parse().map_err(|_| {
            StudyError::Invalid(format!("SLURM_ARRAY_TASK_ID = `{v}` is not a job index"))
        })
    }

    fn exe() -> Result<PathBuf, StudyError> {
        std::env::current_exe().map_err(|e| StudyError::Io {
            path: PathBuf::from("agsc"),
            source: e,
        })
    }

    /// Runs `agsc study …`.
    ///
    /// # Errors
    /// Any [`StudyError`].
    pub fn study(cmd: StudyCmd) -> Result<(), StudyError> {
        match cmd {
            StudyCmd::Plan { file, out, tps } => plan_command(&file, &out, &tps)?,
            StudyCmd::Run {
                dir,
                index,
                threads,
                progress,
            } => {
                let i = index_from_env(index)?;
                let o = study::run_job(&dir, i, threads, progress)?;
                eprintln!("job {i}: {o:?}");
            }
            StudyCmd::Local { dir, jobs, order } => {
                let c = study::run_local(&dir, &exe()?, jobs, order, true)?;
                eprintln!(
                    "{} jobs done; run `agsc study collect {}`",
                    c.done,
                    dir.display()
                );
            }
            StudyCmd::Slurm {
                dir,
                max_parallel,
                partition,
                cpus_per_task,
                time,
                all,
                submit,
                wait,
            } => {
                let opts = study::SlurmOptions {
                    max_parallel,
                    partition,
                    cpus_per_task,
                    time,
                    all,
                };
                slurm_command(&dir, &opts, submit, wait)?;
            }
            StudyCmd::Collect {
                dir,
                bootstrap,
                seed,
            } => {
                let opt = stats::StatsOptions {
                    reps: bootstrap,
                    seed,
                    conf: 0.95,
                };
                collect_command(&dir, &opt)?;
            }
            StudyCmd::Compare {
                x,
                y,
                bootstrap,
                seed,
                json,
            } => {
                let opt = stats::StatsOptions {
                    reps: bootstrap,
                    seed,
                    conf: 0.95,
                };
                let (xd, xm) = split_side(&x)?;
                let (yd, ym) = split_side(&y)?;
                let c = super::compare::compare(
                    super::compare::Side {
                        dir: &xd,
                        method: xm,
                    },
                    super::compare::Side {
                        dir: &yd,
                        method: ym,
                    },
                    &opt,
                )?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&c).unwrap_or_default());
                } else {
                    print!("{}", super::compare::markdown(&c));
                }
            }
            StudyCmd::Status { dir } => status_command(&dir)?,
        }
        Ok(())
    }

    /// `agsc study plan`: writes the plan and prints the runs and the projected compute.
    fn plan_command(file: &Path, out: &Path, tps: &[String]) -> Result<(), StudyError> {
        let tps = parse_tps(tps)?;
        let p = study::plan(study::read_study(file)?)?;
        study::write_plan(&p, out)?;
        let pr = study::project(&p.jobs, &tps);
        println!(
            "study {}: {} runs, {} transitions in all, written to {}",
            p.study.name,
            pr.runs,
            pr.transitions,
            out.join(study::JOBS_FILE).display()
        );
        for (m, min) in &pr.per_method {
            println!("  {m:<24} {:>10.2} min", min);
        }
        println!(
            "projected compute: {:.2} min = {:.2} h sequential on one machine like the one `agsc bench train` measured{}",
            pr.minutes,
            pr.minutes / 60.0,
            if tps.is_empty() { " (built-in figures of BENCHMARKS-train.md, idle 2-core AVX2 machine; --tps replaces them)" } else { "" }
        );
        Ok(())
    }

    /// `agsc study slurm`: writes the array script and, with `submit`, submits it.
    fn slurm_command(
        dir: &Path,
        opts: &study::SlurmOptions,
        submit: bool,
        wait: bool,
    ) -> Result<(), StudyError> {
        let Some((script, n)) = study::write_slurm_script(dir, &exe()?, opts)? else {
            eprintln!("every job is finished; nothing to submit");
            return Ok(());
        };
        eprintln!("wrote {} ({n} array tasks)", script.display());
        if submit {
            let id = study::submit(&script, wait)?;
            println!("{id}");
            eprintln!(
                "submitted Slurm job {id}{}",
                if wait { " (finished)" } else { "" }
            );
        } else {
            eprintln!("submit with: sbatch {}", script.display());
        }
        Ok(())
    }

    /// `agsc study collect`: evaluates what is missing, aggregates, and says what is left.
    fn collect_command(dir: &Path, opt: &stats::StatsOptions) -> Result<(), StudyError> {
        let c = study::collect(dir, opt)?;
        eprintln!(
            "{} runs aggregated ({} evaluated now), {} not finished; {} files in {}",
            c.runs,
            c.evaluated_now,
            c.missing.len(),
            c.files.len(),
            dir.join("results").display()
        );
        for (i, d) in c.missing.iter().take(10) {
            eprintln!("  not finished: job {i} ({d})");
        }
        Ok(())
    }

    /// `STUDY_DIR:METHOD` → (directory, method); the method is what follows the last colon.
    fn split_side(s: &str) -> Result<(PathBuf, &str), StudyError> {
        match s.rsplit_once(':') {
            Some((d, m)) if !d.is_empty() && !m.is_empty() => Ok((PathBuf::from(d), m)),
            _ => Err(StudyError::Invalid(format!(
                "{s}: expected STUDY_DIR:METHOD, e.g. studies/budget:hi-madrl-2m-linear"
            ))),
        }
    }

    /// `agsc study status`: every job's state, then the counts.
    fn status_command(dir: &Path) -> Result<(), StudyError> {
        let (_, jobs) = study::load(dir)?;
        for j in &jobs {
            println!(
                "{:>5} {:<14} {}",
                j.index,
                format!("{:?}", study::job_state(dir, j)),
                j.run_dir
            );
        }
        let c = study::counts(dir, &jobs);
        println!(
            "{} done, {} trained, {} interrupted, {} not started",
            c.done, c.trained, c.partial, c.fresh
        );
        Ok(())
    }

    /// Runs `agsc plot …`.
    ///
    /// # Errors
    /// Any [`StudyError`].
    pub fn plot(cmd: PlotCmd) -> Result<(), StudyError> {
        match cmd {
            PlotCmd::Trajectory {
                campus,
                actions,
                out,
                title,
                scenario,
            } => trajectory_command(&campus, &actions, &out, title, &scenario)?,
            PlotCmd::Lcf { run, out } => {
                plots::lcf_figure(&run, &out)?;
                eprintln!("wrote {}", out.display());
            }
        }
        Ok(())
    }

    /// `agsc plot trajectory`: replays the action file and draws its map.
    fn trajectory_command(
        campus: &str,
        actions: &Path,
        out: &Path,
        title: Option<String>,
        scenario: &ScenarioOverrides,
    ) -> Result<(), StudyError> {
        plots::trajectory_file(campus, scenario, actions, out, title)?;
        eprintln!("wrote {}", out.display());
        Ok(())
    }
}
