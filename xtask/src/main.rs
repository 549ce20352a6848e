//! `cargo xtask validate` and `cargo xtask test`; see `validation/README.md`.

#![allow(clippy::print_stdout)] // printing results is this binary's job

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use xtask::{die, plates, workspace_root};

const USAGE: &str = "usage:
  cargo xtask validate [--data-dir DIR] [--out DIR] [--die-count N] [--rho-end RHO] [--die-budget S] [--no-die]
                         [--die-steps 25,50,125,250] [--die-tols 1e-4,1e-6,1e-8]
      plate datasets of DIR (default validation/data) against every registered law, the Hertz
      closed forms, and the die-compaction error-vs-time study; outputs in DIR (default
      target/validate)
  cargo xtask bench [reference] <config.toml> [--time-limit SECONDS] [--resume CHECKPOINT]
      one whole die-compaction run of the config (release build), recorded with the machine and
      the command in target/bench/<config-name>.json (wall time, peak memory, steps, Newton
      iterations per step, cut-backs, seconds per phase); with a time limit the run stops in
      the step under way once it is spent and the record says how far it got; with a
      checkpoint the run goes on from it and the record counts this run's steps apart
  cargo xtask plot <out-dir> <label>=<run-dir or steps.csv>... [--at 0.6,0.7,0.8,0.9,1.0]
      Z, punch and die-wall pressure against relative density for the runs, as z.svg,
      punch.svg and die_wall.svg in out-dir, and a Markdown table at the densities (printed and
      written to out-dir/table.md); for each run given as a folder with distributions.csv, its
      contact-force distributions at the jamming onset and the last step (forces_<label>.svg,
      with the bead-pack fit of Mueth et al.) and their moments (forces.md)
  cargo xtask test
      cargo nextest run --workspace --all-targets --cargo-profile ci (or cargo test), the doctests,
      then validate";

struct ValidateArgs {
    data_dir: PathBuf,
    out: PathBuf,
    die: Option<die::Study>,
}

fn parse_validate(args: &[String]) -> Result<ValidateArgs> {
    let root = workspace_root();
    let mut a = ValidateArgs {
        data_dir: root.join("validation/data"),
        out: root.join("target/validate"),
        die: Some(die::Study::default()),
    };
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let mut value = || {
            it.next()
                .with_context(|| format!("{flag} needs a value\n{USAGE}"))
        };
        match flag.as_str() {
            "--data-dir" => a.data_dir = PathBuf::from(value()?),
            "--out" => a.out = PathBuf::from(value()?),
            "--no-die" => a.die = None,
            "--die-count" => {
                let n = parsed(flag, value()?, |&n: &usize| n > 0, "a count > 0")?;
                if let Some(d) = a.die.as_mut() {
                    d.count = n;
                }
            }
            "--rho-end" => {
                let r = parsed(
                    flag,
                    value()?,
                    |&r: &f64| r > 0.0 && r <= 1.0,
                    "0 < rho <= 1",
                )?;
                if let Some(d) = a.die.as_mut() {
                    d.rho_end = r;
                }
            }
            "--die-budget" => {
                let b = parsed(flag, value()?, |&b: &f64| b >= 0.0, "seconds >= 0")?;
                if let Some(d) = a.die.as_mut() {
                    d.budget_s = b;
                }
            }
            "--die-steps" | "--die-tols" => {
                let list = positive_list(flag, value()?)?;
                if let Some(d) = a.die.as_mut() {
                    if flag == "--die-steps" {
                        d.steps = list.iter().map(|x| *x as usize).collect();
                    } else {
                        d.tolerances = list;
                    }
                }
            }
            other => bail!("unknown argument `{other}`\n{USAGE}"),
        }
    }
    Ok(a)
}

/// The value `v` of `flag` as a non-empty comma-separated list of positive numbers;
/// otherwise an error naming the flag and the value.
fn positive_list(flag: &str, v: &str) -> Result<Vec<f64>> {
    v.split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .ok()
        .filter(|l| !l.is_empty() && l.iter().all(|x| *x > 0.0))
        .with_context(|| {
            format!("{flag} = {v} is invalid: expected a comma-separated list of positive numbers")
        })
}

/// The value `v` of `flag` parsed, if `ok` accepts it; otherwise an error naming the flag,
/// the value and what was `expected`.
fn parsed<T: std::str::FromStr>(
    flag: &str,
    v: &str,
    ok: impl Fn(&T) -> bool,
    expected: &str,
) -> Result<T> {
    v.parse()
        .ok()
        .filter(ok)
        .with_context(|| format!("{flag} = {v} is invalid: expected {expected}"))
}

fn validate(a: &ValidateArgs) -> Result<()> {
    let t_all = Instant::now();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    println!("plate validation: datasets in {}", a.data_dir.display());
    let t = Instant::now();
    let report = plates::validate(&a.data_dir, true, Some(&a.out))?;
    print!("{}", report.table());
    println!(
        "plate validation took {:.2} s; per-point errors in {}",
        t.elapsed().as_secs_f64(),
        a.out.join("plates_points.csv").display()
    );
    let failures = report.failures.clone();
    if let Some(study) = &a.die {
        println!();
        let res = die::run(study, &a.out.join("die"), |s| println!("{s}"))?;
        print!("{}", res.table());
        std::fs::write(a.out.join("error_vs_time.csv"), res.csv())?;
        std::fs::write(a.out.join("error_vs_time.svg"), res.svg())?;
        println!(
            "wrote {} and {}",
            a.out.join("error_vs_time.csv").display(),
            a.out.join("error_vs_time.svg").display()
        );
        let ref_steps = study.steps.iter().copied().max().unwrap_or(0);
        let ref_tol = study
            .tolerances
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        if let Some(r) = res
            .runs
            .iter()
            .find(|r| r.problem.is_some() && r.steps == ref_steps && r.tol == ref_tol)
        {
            // A study, not a check: reported, not failed.
            println!(
                "WARNING: die study: the reference run ({ref_steps} steps, tol {ref_tol:e}) did not complete ({}); no deviations computed",
                r.problem.as_deref().unwrap_or("?")
            );
        }
    }
    println!("\nvalidate took {:.1} s", t_all.elapsed().as_secs_f64());
    if !failures.is_empty() {
        for f in &failures {
            println!("FAILED: {f}");
        }
        bail!("validation failed: {} check(s) missed", failures.len());
    }
    println!("validation passed");
    Ok(())
}

fn cargo(root: &Path, args: &[&str]) -> Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    println!("$ cargo {}", args.join(" "));
    let status = Command::new(&cargo)
        .args(args)
        .current_dir(root)
        .status()
        .with_context(|| format!("cannot run {cargo}"))?;
    if !status.success() {
        bail!("`cargo {}` failed ({status})", args.join(" "));
    }
    Ok(())
}

fn test() -> Result<()> {
    let root = workspace_root();
    let cargo_bin = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let has_nextest = Command::new(&cargo_bin)
        .args(["nextest", "--version"])
        .output()
        .is_ok_and(|o| o.status.success());
    if has_nextest {
        cargo(
            &root,
            &[
                "nextest",
                "run",
                "--workspace",
                "--all-targets",
                "--cargo-profile",
                "ci",
            ],
        )?;
    } else {
        println!("cargo-nextest is not installed; using cargo test");
        cargo(&root, &["test", "--workspace", "--profile", "ci"])?;
    }
    cargo(&root, &["test", "--workspace", "--doc", "--profile", "ci"])?;
    validate(&parse_validate(&[])?)
}

/// Errors are printed with their causes and no backtrace (whatever RUST_BACKTRACE says), and
/// exit with status 1.
fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("validate") => validate(&parse_validate(&args[1..])?),
        Some("test") if args.len() == 1 => test(),
        Some("bench") => {
            let mut rest = Vec::new();
            let mut time_limit = None;
            let mut resume = None;
            let mut it = args[1..].iter().filter(|a| *a != "reference");
            while let Some(a) = it.next() {
                if a == "--resume" {
                    resume = Some(PathBuf::from(
                        it.next().context("--resume needs a checkpoint.json")?,
                    ));
                } else if a == "--time-limit" {
                    let v = it
                        .next()
                        .context("--time-limit needs a number of seconds")?;
                    time_limit = Some(parsed(
                        "--time-limit",
                        v,
                        |s: &f64| s.is_finite() && *s > 0.0,
                        "a positive number of seconds",
                    )?);
                } else {
                    rest.push(a);
                }
            }
            let [config] = rest.as_slice() else {
                bail!("bench needs one config file\n{USAGE}");
            };
            let command = format!("cargo xtask {}", args.join(" "));
            let (path, line) = xtask::bench::bench(
                Path::new(config),
                &workspace_root(),
                &command,
                time_limit,
                resume.as_deref(),
            )?;
            println!("{line}\nwrote {}", path.display());
            Ok(())
        }
        Some("plot") => {
            let mut at = vec![0.6, 0.65, 0.7, 0.8, 0.9, 1.0];
            let mut rest = Vec::new();
            let mut it = args[1..].iter();
            while let Some(a) = it.next() {
                if a == "--at" {
                    let v = it.next().context("--at needs a list of densities")?;
                    at = positive_list("--at", v)?;
                } else {
                    rest.push(a.as_str());
                }
            }
            let [out, specs @ ..] = rest.as_slice() else {
                bail!("plot needs an output folder and runs\n{USAGE}");
            };
            if specs.is_empty() {
                bail!("plot needs at least one label=run\n{USAGE}");
            }
            let runs = specs
                .iter()
                .map(|s| xtask::plot::Run::read(s))
                .collect::<Result<Vec<_>>>()?;
            let out = Path::new(out);
            let table = xtask::plot::plot(&runs, out, &at)?;
            std::fs::write(out.join("table.md"), &table)
                .with_context(|| format!("writing {}", out.join("table.md").display()))?;
            println!(
                "{table}wrote z.svg, punch.svg, die_wall.svg and table.md in {}",
                out.display()
            );
            // Force distributions of the runs given as folders that hold them.
            let mut forces = Vec::new();
            for spec in specs {
                let Some((label, dir)) = spec.split_once('=') else {
                    continue;
                };
                let dir = Path::new(dir);
                if dir.join("distributions.csv").is_file() {
                    let f = xtask::forces::read(label, dir)?;
                    let svg = xtask::forces::plot(&f, out)?;
                    println!("wrote {}", svg.display());
                    forces.push(f);
                }
            }
            if !forces.is_empty() {
                let t = xtask::forces::table(&forces);
                let path = out.join("forces.md");
                std::fs::write(&path, &t).with_context(|| format!("writing {}", path.display()))?;
                println!("{t}wrote {}", path.display());
            }
            Ok(())
        }
        Some("-h" | "--help") | None => {
            println!("{USAGE}");
            Ok(())
        }
        Some(other) => bail!("unknown subcommand `{other}`\n{USAGE}"),
    }
}
