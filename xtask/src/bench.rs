//! `cargo xtask bench [reference] <config>`: one whole run in the release build, recorded with
//! the machine and the command into `target/bench/<config-name>.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use grainpress_driver::config::{RunConfig, read};
use serde_json::{Value, json};

/// What the machine is, as far as a benchmark record needs it.
pub fn machine() -> Value {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    let mem_kib = std::fs::read_to_string("/proc/meminfo")
        .unwrap_or_default()
        .lines()
        .find(|l| l.starts_with("MemTotal"))
        .and_then(|l| {
            l.split_whitespace()
                .nth(1)
                .and_then(|v| v.parse::<u64>().ok())
        })
        .unwrap_or(0);
    json!({
        "cpu": model,
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        "memory_bytes": mem_kib * 1024,
        "os": std::env::consts::OS,
    })
}

/// The one-minute load average, from /proc/loadavg (None where there is none).
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The commit checked out in `root` and whether tracked files differ from it (None outside
/// a git checkout).
fn commit(root: &Path) -> Option<(String, bool)> {
    let git = |args: &[&str]| {
        let out = std::process::Command::new("git")
            .current_dir(root)
            .args(args)
            .output()
            .ok()?;
        out.status
            .success()
            .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    let id = git(&["rev-parse", "HEAD"])?;
    let dirty = !git(&["status", "--porcelain", "--untracked-files=no"])?.is_empty();
    Some((id, dirty))
}

/// What a run's times depend on besides the code and the machine, taken as it starts: the
/// commit and how busy the machine already is (a run beside another gets about half of this
/// 2-core machine). Its threads are the run's own report (summary.json).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Conditions {
    /// The commit and whether the checkout differed from it.
    pub commit: Option<(String, bool)>,
    /// The one-minute load average just before the run.
    pub load_average: Option<f64>,
}

impl Conditions {
    /// Those of a run about to start in `root`.
    pub fn now(root: &Path) -> Self {
        Self {
            commit: commit(root),
            load_average: load_average(),
        }
    }
}

/// Builds the release driver, runs `config` with it and writes the record; returns its path
/// and a one-line summary. The run is a separate process of the release build, so the
/// numbers are those a user gets (the xtask itself is built with debug assertions).
/// With `time_limit` (seconds) the run stops in the step under way once it is spent; with
/// `resume` (a checkpoint.json) the run goes on from it, and the record names it.
pub fn bench(
    config: &Path,
    root: &Path,
    command: &str,
    time_limit: Option<f64>,
    resume: Option<&Path>,
) -> Result<(PathBuf, String)> {
    // Validate the config and the checkpoint first: a mistake is reported before a build
    // or a run.
    let _cfg: RunConfig = read(config)?;
    let resumed = resume.map(Resumed::read).transpose()?;
    let name = config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let out = root.join("target/bench").join(&name);
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let built = std::process::Command::new(&cargo)
        .current_dir(root)
        .args(["build", "--release", "-q", "-p", "grainpress-driver"])
        .status()
        .context("running cargo build")?;
    if !built.success() {
        anyhow::bail!("cargo build --release -p grainpress-driver failed ({built})");
    }
    let exe = root.join("target/release/grainpress");
    let conditions = Conditions::now(root);
    let t = Instant::now();
    let mut run = std::process::Command::new(&exe);
    run.arg("run")
        .arg(config)
        .arg("--out")
        .arg(&out)
        .arg("--quiet");
    if let Some(s) = time_limit {
        run.arg("--time-limit").arg(s.to_string());
    }
    if let Some(c) = resume {
        run.arg("--resume").arg(c);
    }
    let status = run
        .status()
        .with_context(|| format!("running {}", exe.display()))?;
    let wall_s = t.elapsed().as_secs_f64();
    // Exit status 3: stopped early, with the outputs of the last converged step; recorded.
    if !status.success() && status.code() != Some(3) {
        anyhow::bail!(
            "{} run {} failed ({status})",
            exe.display(),
            config.display()
        );
    }
    let run = Run {
        config,
        command,
        wall_s,
        time_limit,
        resume: resumed,
        conditions,
    };
    let (record, line) = record(&run, &out)?;
    let path = root.join("target/bench").join(format!("{name}.json"));
    grainpress_io::write_json(&path, &record)?;
    Ok((path, format!("{name}: {line}")))
}

/// How a recorded run was made.
pub struct Run<'a> {
    /// Its config file.
    pub config: &'a Path,
    /// The command line that made it.
    pub command: &'a str,
    /// Wall time of the run process, seconds.
    pub wall_s: f64,
    /// Its time limit, seconds.
    pub time_limit: Option<f64>,
    /// The checkpoint it went on from.
    pub resume: Option<Resumed<'a>>,
    /// How it was started.
    pub conditions: Conditions,
}

/// Where a resumed run started: its checkpoint, the step written into it and the totals it
/// carried.
#[derive(Clone, Copy, Debug)]
pub struct Resumed<'a> {
    /// The checkpoint file.
    pub checkpoint: &'a Path,
    /// The last step of the run that wrote it.
    pub step: u64,
    /// Newton iterations up to that step.
    pub newton_iters: u64,
    /// Relaxation iterations up to that step.
    pub relax_iters: u64,
}

impl<'a> Resumed<'a> {
    /// Reads the resume record of `checkpoint`. Read before the run, since a run writing its
    /// outputs where the checkpoint is would replace it.
    pub fn read(checkpoint: &'a Path) -> Result<Self> {
        let c = checkpoint.display();
        let ck: Value = serde_json::from_str(
            &std::fs::read_to_string(checkpoint)
                .with_context(|| format!("reading the checkpoint {c}"))?,
        )
        .with_context(|| format!("parsing the checkpoint {c}"))?;
        let r = &ck["resume"];
        let field = |k: &str| {
            r[k].as_u64()
                .with_context(|| format!("checkpoint {c}: field resume.{k} missing or not a count"))
        };
        Ok(Self {
            checkpoint,
            step: field("step")?,
            newton_iters: field("newton_iters_total")?,
            relax_iters: field("relax_iters_total")?,
        })
    }
}

/// The benchmark record of the run whose outputs are in `out` (summary.json, steps.csv), and
/// its one-line summary. A resumed run's steps.csv also holds the steps of the run that wrote
/// the checkpoint (with their own times); the record counts the steps this run made apart
/// (`resumed_from`, `steps_in_run`, `newton_iters_in_run`, `relax_iters_in_run`).
pub fn record(run: &Run<'_>, out: &Path) -> Result<(Value, String)> {
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).context("summary.json")?,
    )?;
    let mut rows = csv::Reader::from_path(out.join("steps.csv")).context("steps.csv")?;
    let mut per_step = Vec::new();
    let mut rho_max: f64 = 0.0;
    for row in rows.deserialize::<serde_json::Map<String, Value>>() {
        let row = row.context("steps.csv")?;
        let num = |k: &str| -> Value {
            row.get(k)
                .and_then(|v| {
                    v.as_str()
                        .and_then(|s| s.parse::<f64>().ok())
                        .or(v.as_f64())
                })
                .map(Value::from)
                .unwrap_or(Value::Null)
        };
        rho_max = rho_max.max(num("rho").as_f64().unwrap_or(0.0));
        per_step.push(json!({"step": num("step"), "rho": num("rho"),
            "newton_iters": num("newton_iters"), "relax_iters": num("relax_iters"),
            "substeps": num("substeps"), "wall_s": num("wall_s"),
            "converged": row.get("converged").and_then(|v| v.as_bool().or(v.as_str().map(|s| s == "true"))),
            "max_imbalance_rel": num("max_imbalance_rel")}));
    }
    let p = &summary["protocol"];
    let t = &summary["timing"];
    let (wall_s, time_limit) = (run.wall_s, run.time_limit);
    let resumed = run.resume.as_ref();
    let count = |k: &str| p[k].as_u64().unwrap_or(0);
    let (from_step, from_newton, from_relax) =
        resumed.map_or((0, 0, 0), |r| (r.step, r.newton_iters, r.relax_iters));
    let steps_in_run = count("steps_done").saturating_sub(from_step);
    // When the run started, by its own log's clock (its first line).
    let started = std::fs::read_to_string(out.join("log.jsonl"))
        .ok()
        .and_then(|log| {
            let first: Value = serde_json::from_str(log.lines().next()?).ok()?;
            Some(first["timestamp"].clone())
        })
        .unwrap_or(Value::Null);
    let c = &run.conditions;
    let record = json!({
        "config": run.config.display().to_string(),
        "command": run.command,
        "machine": machine(),
        "started": started,
        "commit": c.commit.as_ref().map(|(id, dirty)| json!({"id": id, "dirty": dirty})),
        "threads": summary["threads"],
        "load_average_at_start": c.load_average,
        "build": "release",
        "n_particles": summary["n_particles"],
        "law": summary["law"],
        "wall_s": wall_s,
        "peak_rss_bytes": summary["peak_rss_bytes"],
        "steps": p["steps_done"],
        "steps_planned": p["steps"],
        "rho_max": rho_max,
        "newton_iters_total": p["newton_iters_total"],
        "relax_iters_total": p["relax_iters_total"],
        "cutbacks": p["cutbacks"],
        "unconverged_steps": p["unconverged_steps"],
        "time_limit_s": time_limit,
        "resumed_from": resumed.map(|r| json!({
            "checkpoint": r.checkpoint.display().to_string(),
            "step": r.step,
        })),
        "steps_in_run": steps_in_run,
        "newton_iters_in_run": count("newton_iters_total").saturating_sub(from_newton),
        "relax_iters_in_run": count("relax_iters_total").saturating_sub(from_relax),
        "stopped": p["stopped"],
        "jamming_onset": summary["jamming_onset"],
        "accuracy": summary["accuracy"],
        "phases_s": {
            "packing": t["packing_s"],
            "neighbour_search": t["neighbour_s"],
            "relaxation": t["relax_s"],
            "law_evaluation_and_assembly": t["evaluate_s"],
            "factorisation": t["factor_s"],
            "linear_solve": t["solve_s"],
            "line_search": t["line_search_s"],
            "output": t["output_s"],
        },
        "linear": summary["linear"],
        "per_step": per_step,
    });
    let resumed_note = resumed.map_or_else(String::new, |r| {
        format!(
            " (resumed after step {}: {steps_in_run} steps in this run)",
            r.step
        )
    });
    let line = format!(
        "{} spheres, {} of {} steps to rho {rho_max:.4}{resumed_note} ({} accepted without converging), {wall_s:.1} s, {} Newton iterations, {} relaxation iterations, {} cut-backs, peak RSS {:.0} MiB",
        summary["n_particles"],
        p["steps_done"],
        p["steps"],
        p["unconverged_steps"].as_array().map_or(0, Vec::len),
        p["newton_iters_total"],
        p["relax_iters_total"],
        p["cutbacks"],
        summary["peak_rss_bytes"].as_f64().unwrap_or(0.0) / (1024.0 * 1024.0)
    );
    Ok((record, line))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The outputs of a run that went on from a checkpoint written after step 2 and made
    /// steps 3 and 4, step 3 accepted without converging.
    fn resumed_outputs(dir: &Path) -> PathBuf {
        let timing = json!({"total_s": 9.0, "packing_s": 0.1, "neighbour_s": 1.0,
            "relax_s": 5.0, "evaluate_s": 0.5, "line_search_s": 0.2, "factor_s": 2.0,
            "solve_s": 0.1, "output_s": 0.1});
        let summary = json!({
            "n_particles": 50, "law": "hertz", "peak_rss_bytes": 1048576, "threads": 1,
            "jamming_onset": {"step": 2, "rho": 0.61},
            "protocol": {"steps_done": 4, "steps": 10, "newton_iters_total": 9,
                "relax_iters_total": 700, "cutbacks": 1, "unconverged_steps": [3],
                "stopped": null},
            "timing": timing, "linear": {"numeric": 9},
        });
        std::fs::write(dir.join("summary.json"), summary.to_string()).unwrap();
        std::fs::write(
            dir.join("steps.csv"),
            "step,rho,newton_iters,relax_iters,substeps,wall_s,converged,max_imbalance_rel\n\
             1,0.60,0,100,1,0.5,true,1e-9\n\
             2,0.61,2,200,1,0.7,true,1e-9\n\
             3,0.63,4,300,1,1.5,false,0.02\n\
             4,0.62,3,100,2,1.1,true,3e-9\n",
        )
        .unwrap();
        let ck = dir.join("checkpoint.json");
        let resume = json!({"resume": {"step": 2, "h0": 1e-3, "newton_iters_total": 2,
            "relax_iters_total": 300, "cutbacks": 0, "unconverged_steps": []}});
        std::fs::write(&ck, resume.to_string()).unwrap();
        ck
    }

    #[test]
    fn a_resumed_run_is_recorded_with_its_checkpoint_and_its_own_steps() {
        let dir = tempfile::tempdir().unwrap();
        let ck = resumed_outputs(dir.path());
        std::fs::write(
            dir.path().join("log.jsonl"),
            "{\"timestamp\":\"2026-01-02T03:04:05.6Z\",\"level\":\"INFO\"}\n\
             {\"timestamp\":\"2026-01-02T03:09:00Z\",\"level\":\"INFO\"}\n",
        )
        .unwrap();
        let run = Run {
            config: Path::new("configs/x.toml"),
            command: "cargo xtask bench reference configs/x.toml --resume ck.json",
            wall_s: 4.2,
            time_limit: Some(60.0),
            resume: Some(Resumed::read(&ck).unwrap()),
            conditions: Conditions {
                commit: Some(("0123abc".into(), true)),
                load_average: Some(1.02),
            },
        };
        let (r, line) = record(&run, dir.path()).unwrap();
        assert_eq!(r["resumed_from"]["step"], 2);
        assert_eq!(r["resumed_from"]["checkpoint"], ck.display().to_string());
        assert_eq!(r["steps"], 4);
        assert_eq!(r["steps_in_run"], 2);
        assert_eq!(r["newton_iters_in_run"], 7);
        assert_eq!(r["relax_iters_in_run"], 400);
        assert_eq!(r["rho_max"], 0.63);
        assert_eq!(r["wall_s"], 4.2);
        assert_eq!(r["time_limit_s"], 60.0);
        assert_eq!(r["unconverged_steps"], json!([3]));
        assert_eq!(r["per_step"].as_array().unwrap().len(), 4);
        assert_eq!(r["per_step"][2]["converged"], false);
        assert_eq!(r["per_step"][3]["substeps"], 2.0);
        assert_eq!(r["phases_s"]["factorisation"], 2.0);
        assert_eq!(r["commit"], json!({"id": "0123abc", "dirty": true}));
        assert_eq!(r["threads"], 1);
        assert_eq!(r["load_average_at_start"], 1.02);
        assert_eq!(r["started"], "2026-01-02T03:04:05.6Z");
        assert!(
            line.contains("4 of 10 steps to rho 0.6300 (resumed after step 2: 2 steps in this run) (1 accepted"),
            "{line}"
        );
    }

    #[test]
    fn a_fresh_run_counts_all_its_steps_as_its_own() {
        let dir = tempfile::tempdir().unwrap();
        resumed_outputs(dir.path());
        let run = Run {
            config: Path::new("configs/x.toml"),
            command: "cargo xtask bench configs/x.toml",
            wall_s: 9.0,
            time_limit: None,
            resume: None,
            conditions: Conditions::default(),
        };
        let (r, line) = record(&run, dir.path()).unwrap();
        assert_eq!(r["resumed_from"], Value::Null);
        assert_eq!(r["commit"], Value::Null);
        assert_eq!(r["started"], Value::Null);
        assert_eq!(r["steps_in_run"], 4);
        assert_eq!(r["newton_iters_in_run"], 9);
        assert!(!line.contains("resumed"), "{line}");
    }

    #[test]
    fn a_checkpoint_without_its_resume_record_is_an_error_naming_file_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let ck = resumed_outputs(dir.path());
        std::fs::write(&ck, r#"{"resume": {"step": 2}}"#).unwrap();
        let e = format!("{:#}", Resumed::read(&ck).unwrap_err());
        assert!(e.contains("checkpoint.json"), "{e}");
        assert!(e.contains("resume.newton_iters_total"), "{e}");
    }
}
