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

/// Builds the release driver, runs `config` with it and writes the record; returns its path
/// and a one-line summary. The run is a separate process of the release build, so the
/// numbers are those a user gets (the xtask itself is built with debug assertions).
/// With `time_limit` (seconds) the run stops in the step under way once it is spent.
pub fn bench(
    config: &Path,
    root: &Path,
    command: &str,
    time_limit: Option<f64>,
) -> Result<(PathBuf, String)> {
    // Validate the config first: a mistake is reported before a build or a run.
    let _cfg: RunConfig = read(config)?;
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
            "converged": row.get("converged").and_then(Value::as_str).map(|s| s == "true"),
            "max_imbalance_rel": num("max_imbalance_rel")}));
    }
    let p = &summary["protocol"];
    let t = &summary["timing"];
    let record = json!({
        "config": config.display().to_string(),
        "command": command,
        "machine": machine(),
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
        "stopped": p["stopped"],
        "jamming_onset": summary["jamming_onset"],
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
    let path = root.join("target/bench").join(format!("{name}.json"));
    grainpress_io::write_json(&path, &record)?;
    let line = format!(
        "{name}: {} spheres, {} of {} steps to rho {rho_max:.4} ({} accepted without converging), {wall_s:.1} s, {} Newton iterations, {} relaxation iterations, {} cut-backs, peak RSS {:.0} MiB",
        summary["n_particles"],
        p["steps_done"],
        p["steps"],
        p["unconverged_steps"].as_array().map_or(0, Vec::len),
        p["newton_iters_total"],
        p["relax_iters_total"],
        p["cutbacks"],
        summary["peak_rss_bytes"].as_f64().unwrap_or(0.0) / (1024.0 * 1024.0)
    );
    Ok((path, line))
}
