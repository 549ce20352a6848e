//! `grainpress plates` and `grainpress box`: single-sphere protocols for any registered law.

use std::path::PathBuf;

use anyhow::Result;
use grainpress_loading::plates::{self, Enclosure};
use grainpress_model::SystemConfig;
use grainpress_solver::{LinearSolvers, Newton};

use crate::output::OutputDir;

/// Options of the single-sphere protocols.
#[derive(clap::Args, Debug, Clone)]
pub struct PlatesArgs {
    /// Contact law (see `grainpress laws list`).
    #[arg(long, default_value = "hertz")]
    pub law: String,
    /// Poisson ratio of the sphere.
    #[arg(long, default_value_t = 0.35)]
    pub nu: f64,
    /// Largest plate displacement d/R.
    #[arg(long, default_value_t = 0.2)]
    pub dmax: f64,
    /// Number of equal increments.
    #[arg(long, default_value_t = 40)]
    pub steps: usize,
    /// Output folder.
    #[arg(long, default_value = "out/plates")]
    pub out: PathBuf,
}

/// Runs the protocol and writes `plates.csv` or `box.csv`; returns the text to print.
pub fn run(args: &PlatesArgs, enclosure: Enclosure) -> Result<String> {
    let material = grainpress_core::Material {
        young_modulus: 1.0,
        poisson_ratio: args.nu,
    };
    material
        .validate()
        .map_err(|e| anyhow::anyhow!("--nu: {e}"))?;
    if !(args.dmax.is_finite() && args.dmax > 0.0 && args.dmax < 1.0) {
        anyhow::bail!("--dmax = {} is invalid: expected 0 < d/R < 1", args.dmax);
    }
    if args.steps == 0 {
        anyhow::bail!("--steps = 0 is invalid: expected at least 1");
    }
    let law = crate::law_by_name(&args.law)?.build()?;
    let res = plates::run(
        law,
        args.nu,
        enclosure,
        args.dmax,
        args.steps,
        SystemConfig {
            neighbour_margin: 0.5,
            ..Default::default()
        },
        &Newton::default(),
        &mut LinearSolvers::default(),
    );
    let name = match enclosure {
        Enclosure::TwoPlates => "plates.csv",
        Enclosure::Box => "box.csv",
        Enclosure::StackedPair => "pair.csv",
    };
    let out = OutputDir::create(&args.out)?;
    out.write_csv(name, &res.records)?;
    let mut s = format!(
        "wrote {} ({} increments)\n",
        out.path(name).display(),
        res.records.len()
    );
    if let Some((d, status)) = res.stopped {
        s += &format!(
            "stopped at d/R = {d:.5}: no equilibrium found ({status:?}); the law loses its solution here (limit point)\n"
        );
    }
    Ok(s)
}
