//! `grainpress pack`: ballistic deposition to `packing.csv` and `summary.json`.

use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use serde::Serialize;

use crate::config::PackConfig;
use crate::output::OutputDir;

#[derive(Serialize)]
struct PackSummary<'a> {
    n: usize,
    seed: u64,
    time_s: f64,
    packing_fraction_bulk: f64,
    packing_fraction_overall: f64,
    bed_height_m: f64,
    die_radius_m: f64,
    config: &'a grainpress_packing::DepositionConfig,
    spheres_capped: usize,
    spheres_stuck: usize,
    max_rolling_events: usize,
    near_wall_profile: Vec<ProfileRow>,
}

#[derive(Serialize)]
struct ProfileRow {
    distance_from_wall_over_r: f64,
    packing_fraction: f64,
}

/// Deposits the bed of `cfg` and writes the outputs into `out`; returns the text to print.
pub fn pack(cfg: &PackConfig, origin: &Path, out: &Path) -> Result<String> {
    let d = &cfg.packing;
    d.validate()
        .map_err(|e| anyhow::anyhow!("{}: packing: {e}", origin.display()))?;
    let t = Instant::now();
    let p = grainpress_packing::deposit(d)?;
    let time_s = t.elapsed().as_secs_f64();
    let bulk = grainpress_packing::bulk_packing_fraction(&p.centers, &p.radii, p.die_radius)?;
    let overall = p.relative_density();
    let r_mean = p.radii.iter().sum::<f64>() / p.radii.len().max(1) as f64;
    let profile = grainpress_packing::radial_profile(
        &p.centers,
        &p.radii,
        p.die_radius,
        0.5 * r_mean,
        6.0 * r_mean,
    )
    .unwrap_or_default();
    let out = OutputDir::create(out)?;
    let header = vec![
        (
            "generator".to_string(),
            "grainpress ballistic deposition".to_string(),
        ),
        ("config".to_string(), origin.display().to_string()),
        ("count".to_string(), d.count.to_string()),
        ("seed".to_string(), d.seed.to_string()),
        ("die_radius_m".to_string(), format!("{:e}", d.die_radius)),
        ("radius".to_string(), serde_json::to_string(&d.radius)?),
    ];
    grainpress_io::packing_csv::write_packing(
        &out.path("packing.csv"),
        &p.centers,
        &p.radii,
        &header,
    )?;
    let s = PackSummary {
        n: p.centers.len(),
        seed: d.seed,
        time_s,
        packing_fraction_bulk: bulk,
        packing_fraction_overall: overall,
        bed_height_m: p.height(),
        spheres_capped: p.stats.capped,
        spheres_stuck: p.stats.stuck,
        max_rolling_events: p.stats.max_rolling_events,
        die_radius_m: p.die_radius,
        config: d,
        near_wall_profile: profile
            .into_iter()
            .map(|b| ProfileRow {
                distance_from_wall_over_r: 0.5 * (b.distance_min + b.distance_max) / r_mean,
                packing_fraction: b.packing_fraction,
            })
            .collect(),
    };
    out.write_json("summary.json", &s)?;
    Ok(format!(
        "deposited {} spheres in {:.2} s; bulk packing fraction {:.4}, overall {:.4}; wrote {}\n",
        s.n,
        time_s,
        bulk,
        overall,
        out.path("packing.csv").display()
    ))
}
