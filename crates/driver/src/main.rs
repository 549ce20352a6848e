//! The `grainpress` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use grainpress_driver::config::{self, PackConfig, RunConfig};
use grainpress_driver::{pack, plates, run};
use grainpress_loading::plates::Enclosure;
use tracing_subscriber::prelude::*;
use tracing_subscriber::{EnvFilter, fmt};

/// Die compaction of granular beds of elastic spheres, with Hertz and nonlocal contact laws.
#[derive(Parser, Debug)]
#[command(name = "grainpress", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// More log output on stderr (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a die compaction; without a config, the embedded default scene.
    Run {
        /// Run configuration (TOML).
        config: Option<PathBuf>,
        /// Output folder (default: out/<config name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Wall-time budget in seconds: past it the step under way stops, the outputs keep
        /// the last converged step and the exit status is 3.
        #[arg(long, value_name = "SECONDS", value_parser = time_limit)]
        time_limit: Option<std::time::Duration>,
        /// Go on from the checkpoint.json of an earlier run of the same law, material and
        /// load path (the solver settings and the protocol's max_cuts, predictor and
        /// unconverged may differ); the bed is the checkpoint's.
        #[arg(long, value_name = "CHECKPOINT")]
        resume: Option<PathBuf>,
        /// Stop after this load step (exit status 0); its checkpoint.json lets a later run
        /// go on with --resume.
        #[arg(long, value_name = "STEP")]
        stop_after: Option<usize>,
    },
    /// Generate a bed by ballistic deposition from the [packing] section of a config.
    Pack {
        /// Configuration with a [packing] section.
        config: PathBuf,
        /// Output folder (default: out/<config name>).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Contact laws.
    Laws {
        #[command(subcommand)]
        command: LawsCommand,
    },
    /// One sphere between two rigid plates, each moved towards the centre by d.
    Plates(plates::PlatesArgs),
    /// One sphere squeezed equally by six rigid planes (a closing cube).
    Box(plates::PlatesArgs),
}

#[derive(Subcommand, Debug)]
enum LawsCommand {
    /// List every registered law.
    List,
}

fn default_out(config: Option<&Path>) -> PathBuf {
    let stem = config
        .and_then(|c| c.file_stem())
        .map_or("default".into(), |s| s.to_string_lossy().into_owned());
    PathBuf::from("out").join(stem)
}

fn init_logging(verbose: u8, log_file: Option<&Path>) -> Result<()> {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let stderr = fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(level)));
    let file = match log_file {
        Some(p) => {
            if let Some(d) = p.parent() {
                std::fs::create_dir_all(d)
                    .with_context(|| format!("cannot create {}", d.display()))?;
            }
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create log file {}", p.display()))?;
            Some(
                fmt::layer()
                    .json()
                    .with_writer(std::sync::Mutex::new(f))
                    .with_filter(EnvFilter::new("info")),
            )
        }
        None => None,
    };
    tracing_subscriber::registry()
        .with(stderr)
        .with(file)
        .init();
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    faer::set_global_parallelism(faer::Par::Seq);
    match real_main(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Writes a command's report to stdout as it is, with no newline added.
// The binary's single place that writes to stdout; everything else logs or returns text.
#[allow(clippy::print_stdout)]
fn emit(text: &str) {
    print!("{text}");
}

/// `grainpress plates` and `grainpress box`.
fn single_sphere(verbose: u8, args: &plates::PlatesArgs, enclosure: Enclosure) -> Result<ExitCode> {
    init_logging(verbose, None)?;
    emit(&plates::run(args, enclosure)?);
    Ok(ExitCode::SUCCESS)
}

fn real_main(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Run {
            config,
            out,
            quiet,
            time_limit,
            resume,
            stop_after,
        } => {
            let out = out.unwrap_or_else(|| default_out(config.as_deref()));
            let (cfg, origin, base): (RunConfig, String, PathBuf) = match &config {
                Some(p) => (
                    config::read(p)?,
                    p.display().to_string(),
                    p.parent()
                        .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
                ),
                None => (
                    config::parse(config::DEFAULT_CONFIG, "<embedded default config>")?,
                    "<embedded default config>".into(),
                    PathBuf::from("."),
                ),
            };
            // A bad config or checkpoint writes nothing, not even the log.
            cfg.validate(&origin)?;
            let resume = match &resume {
                Some(p) => Some(run::Checkpoint::read(p, &cfg, &origin)?),
                None => None,
            };
            init_logging(cli.verbose, Some(&out.join("log.jsonl")))?;
            let options = run::RunOptions {
                progress: !quiet,
                time_limit,
                resume,
                stop_after,
            };
            let res = run::run(&cfg, &origin, &base, &out, options)?;
            emit(&run::report(&res, &out));
            Ok(match &res.summary.stopped {
                None => ExitCode::SUCCESS,
                Some(_) => ExitCode::from(3),
            })
        }
        Command::Pack { config, out } => {
            init_logging(cli.verbose, None)?;
            let out = out.unwrap_or_else(|| default_out(Some(&config)));
            let cfg: PackConfig = config::read(&config)?;
            let text = pack::pack(&cfg, &config, &out)?;
            emit(&text);
            Ok(ExitCode::SUCCESS)
        }
        Command::Laws {
            command: LawsCommand::List,
        } => {
            emit(&grainpress_driver::laws_list());
            Ok(ExitCode::SUCCESS)
        }
        Command::Plates(args) => single_sphere(cli.verbose, &args, Enclosure::TwoPlates),
        Command::Box(args) => single_sphere(cli.verbose, &args, Enclosure::Box),
    }
}

/// Parses `--time-limit`: a positive, finite number of seconds.
fn time_limit(s: &str) -> Result<std::time::Duration, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(std::time::Duration::from_secs_f64(v)),
        _ => Err(format!("expected a positive number of seconds, got {s:?}")),
    }
}
