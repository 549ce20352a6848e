//! The run configuration: one TOML file, one section per component.
//!
//! ```toml
//! [packing]            # a deposition (see grainpress-packing), or: packing = { file = "bed.csv", die_radius = 5e-3 }
//! [material]           # young_modulus, poisson_ratio
//! [law.hertz]          # any registered law: `grainpress laws list`
//! [protocol.die]       # steps, rho_end, max_cuts
//! [solver]             # tolerance, neighbour_margin, max_iterations, linear
//! [output]             # distributions_every, bin_width, vtk
//! ```
//!
//! Every section rejects unknown fields; every error names the file, the field and the value.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use grainpress_contact::{Coupling, LawSpec};
use grainpress_core::{Material, Real};
use grainpress_loading::die::DieCompaction;
use grainpress_model::{RelaxConfig, SystemConfig, Tangent, Tolerance};
use grainpress_packing::DepositionConfig;
use grainpress_solver::{
    Backtracking, BlockGmres, BlockJacobiCg, CgConfig, Damping, GmresConfig, LinearSolvers, Newton,
    NewtonConfig, Pruned, ReuseConfig, ReusedCholesky,
};
use serde::{Deserialize, Serialize};

/// The embedded default scene of `grainpress run` without a config.
pub const DEFAULT_CONFIG: &str = include_str!("../../../configs/default.toml");

/// Where the bed comes from.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum PackingSource {
    /// Generate it by ballistic deposition.
    Deposit(DepositionConfig),
    /// Read it from a CSV file (x,y,z,r in metres).
    File(PackingFile),
}

/// `packing = { file = "...", die_radius = ... }`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PackingFile {
    /// Path of the CSV, relative to the config file.
    pub file: PathBuf,
    /// Die radius in metres; by default the smallest cylinder around the z axis that holds
    /// the bed.
    #[serde(default)]
    pub die_radius: Option<Real>,
}

impl<'de> Deserialize<'de> for PackingSource {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let v = toml::Value::deserialize(d)?;
        let is_file = v.as_table().is_some_and(|t| t.contains_key("file"));
        if is_file {
            v.try_into()
                .map(PackingSource::File)
                .map_err(serde::de::Error::custom)
        } else {
            v.try_into()
                .map(PackingSource::Deposit)
                .map_err(serde::de::Error::custom)
        }
    }
}

/// `[protocol]`: exactly one protocol.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum Protocol {
    /// Die compaction.
    Die(DieCompaction),
}

/// Which linear solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LinearKind {
    /// Cholesky for symmetric systems. From `[solver.reuse] min_unknowns` (default 30,000:
    /// 10,000 spheres) on, the Cholesky factor is kept across the Newton iterations of a load
    /// step on the same closed contacts as the preconditioner of conjugate gradients, and the
    /// matrix factorised again only when they change. The unsymmetric systems of laws that
    /// couple per particle: LU below `[solver.gmres] min_unknowns` (default 3,000: beds of a
    /// few hundred spheres), GMRES preconditioned by the Cholesky factor of the position
    /// block from there.
    #[default]
    Auto,
    /// Cholesky factorised at every Newton iteration for symmetric systems, LU otherwise.
    Cholesky,
    /// Sparse LU for the unsymmetric systems of laws that couple per particle, at every size
    /// (its memory grows with the contact-to-contact coupling: about 1 GB at 2,000 spheres).
    /// Symmetric systems are stored as one triangle and always go to
    /// Cholesky, so a pairwise law rejects this.
    Lu,
    /// Conjugate gradients with a block-Jacobi preconditioner for the symmetric systems
    /// (settings in `[solver.cg]`), no factorisation and no fill; LU for the unsymmetric
    /// ones.
    Cg,
    /// GMRES for the unsymmetric systems of laws that couple per particle at every size,
    /// preconditioned by the Cholesky factor of their position block (settings in
    /// `[solver.gmres]`): the memory of the Hertz problem's factor instead of an LU of the
    /// whole coupled system. Symmetric systems as under `auto`.
    Gmres,
}

/// `[solver]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverSection {
    /// Force tolerance.
    pub tolerance: Tolerance,
    /// Neighbour-list margin in mean radii.
    pub neighbour_margin: Real,
    /// Newton iteration limit per solve.
    pub max_iterations: usize,
    /// Damping schedule.
    pub damping: Damping,
    /// Line search.
    pub line_search: Backtracking,
    /// Linear solver.
    pub linear: LinearKind,
    /// Settings of `linear = "cg"`.
    pub cg: CgConfig,
    /// When and how `linear = "auto"` reuses a Cholesky factor.
    pub reuse: ReuseConfig,
    /// Settings of GMRES (`linear = "auto"` and `"gmres"`).
    pub gmres: GmresConfig,
    /// Jacobian Newton factorises: "auto" (exact, convex fallback), "material" or "exact".
    pub tangent: Tangent,
    /// Error (in tolerances) above which Newton iterates on the convex approximation of the
    /// Jacobian. Default: 1000 for laws coupling per particle (neither their LU nor their
    /// GMRES tells an indefinite tangent), never for pairwise laws (Cholesky falls back by itself).
    pub convex_above: Option<Real>,
    /// FIRE relaxation before each Newton solve.
    pub relax: RelaxConfig,
}

impl Default for SolverSection {
    fn default() -> Self {
        let s = SystemConfig::default();
        let n = NewtonConfig::default();
        Self {
            tolerance: s.tolerance,
            neighbour_margin: s.neighbour_margin,
            max_iterations: n.max_iterations,
            damping: n.damping,
            line_search: Backtracking::default(),
            linear: LinearKind::Auto,
            cg: CgConfig::default(),
            reuse: ReuseConfig::default(),
            gmres: GmresConfig::default(),
            tangent: s.tangent,
            convex_above: None,
            relax: s.relax,
        }
    }
}

impl SolverSection {
    /// The system settings.
    pub fn system(&self) -> SystemConfig {
        SystemConfig {
            tolerance: self.tolerance,
            neighbour_margin: self.neighbour_margin,
            tangent: self.tangent,
            relax: self.relax,
        }
    }

    /// The linear solvers `linear` names.
    pub fn linear_solvers(&self) -> LinearSolvers {
        match self.linear {
            LinearKind::Cholesky | LinearKind::Lu => LinearSolvers::default(),
            LinearKind::Auto => LinearSolvers {
                symmetric: Box::new(Pruned::new(ReusedCholesky::new(self.reuse))),
                general: Box::new(Pruned::new(BlockGmres::new(self.gmres))),
            },
            LinearKind::Cg => LinearSolvers {
                symmetric: Box::new(Pruned::new(BlockJacobiCg::new(self.cg))),
                ..Default::default()
            },
            LinearKind::Gmres => LinearSolvers {
                symmetric: Box::new(Pruned::new(ReusedCholesky::new(self.reuse))),
                general: Box::new(Pruned::new(BlockGmres::new(GmresConfig {
                    min_unknowns: 0,
                    ..self.gmres
                }))),
            },
        }
    }

    /// The Newton solver for a law of the given coupling.
    pub fn newton(&self, coupling: Coupling) -> Newton {
        let convex_above = self.convex_above.unwrap_or(match coupling {
            Coupling::Pairwise => Real::INFINITY,
            Coupling::PerParticle => 1e3,
        });
        Newton::new(
            NewtonConfig {
                max_iterations: self.max_iterations,
                damping: self.damping,
                convex_above,
                ..Default::default()
            },
            self.line_search,
        )
    }

    fn validate(&self) -> Result<()> {
        let t = self.tolerance;
        positive("solver.tolerance.relative", t.relative)?;
        positive("solver.tolerance.absolute", t.absolute)?;
        positive("solver.neighbour_margin", self.neighbour_margin)?;
        at_least_one("solver.max_iterations", self.max_iterations)?;
        positive("solver.cg.tolerance", self.cg.tolerance)?;
        at_least_one("solver.cg.max_iterations", self.cg.max_iterations)?;
        positive("solver.reuse.tolerance", self.reuse.tolerance)?;
        at_least_one("solver.reuse.max_iterations", self.reuse.max_iterations)?;
        positive("solver.gmres.tolerance", self.gmres.tolerance)?;
        at_least_one("solver.gmres.restart", self.gmres.restart)?;
        at_least_one("solver.gmres.max_iterations", self.gmres.max_iterations)?;
        let r = self.relax;
        positive("solver.relax.min_reduction", r.min_reduction)?;
        non_negative("solver.relax.handover", r.handover)?;
        positive("solver.relax.restart_ratio", r.restart_ratio)?;
        Ok(())
    }
}

/// `[output]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputSection {
    /// Write the distributions every this many steps (the last step always).
    pub distributions_every: usize,
    /// Histogram bin width, in units of the mean.
    pub bin_width: Real,
    /// Also write ParaView files (`vtk/`: the spheres and the force network, VTK XML
    /// PolyData) at the steps the distributions are written.
    pub vtk: bool,
}

impl Default for OutputSection {
    fn default() -> Self {
        Self {
            distributions_every: 1,
            bin_width: 0.1,
            vtk: false,
        }
    }
}

/// A whole run configuration.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The bed.
    pub packing: PackingSource,
    /// The particles' material.
    pub material: Material,
    /// The contact law.
    pub law: Box<dyn LawSpec>,
    /// The loading protocol.
    pub protocol: Protocol,
    /// Solver settings.
    #[serde(default)]
    pub solver: SolverSection,
    /// Output settings.
    #[serde(default)]
    pub output: OutputSection,
}

/// The `[packing]` section alone (what `grainpress pack` reads).
#[derive(Debug, Deserialize)]
pub struct PackConfig {
    /// The deposition.
    pub packing: DepositionConfig,
}

fn non_negative(field: &str, v: Real) -> Result<()> {
    if !(v.is_finite() && v >= 0.0) {
        bail!("{field} = {v} is invalid: expected a finite number >= 0");
    }
    Ok(())
}

fn at_least_one(field: &str, v: usize) -> Result<()> {
    if v == 0 {
        bail!("{field} = 0 is invalid: expected at least 1");
    }
    Ok(())
}

fn positive(field: &str, v: Real) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        bail!("{field} = {v} is invalid: expected a finite number > 0");
    }
    Ok(())
}

/// Parses TOML text of a config, naming `origin` in every error.
pub fn parse<T: serde::de::DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    toml::from_str(text).map_err(|e| anyhow::anyhow!("{origin}: {}", e.to_string().trim_end()))
}

/// Reads and parses a config file.
pub fn read<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config file {}", path.display()))?;
    parse(&text, &path.display().to_string())
}

impl RunConfig {
    /// Checks every section; errors name the file, field and value.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let ctx = |e: anyhow::Error| anyhow::anyhow!("{origin}: {e}");
        self.material
            .validate()
            .map_err(|e| anyhow::anyhow!("{origin}: material.{e}"))?;
        if let PackingSource::Deposit(d) = &self.packing {
            d.validate()
                .map_err(|e| anyhow::anyhow!("{origin}: packing: {e}"))?;
        }
        if let PackingSource::File(PackingFile {
            die_radius: Some(r),
            ..
        }) = &self.packing
        {
            positive("packing.die_radius", *r).map_err(ctx)?;
        }
        self.law
            .validate()
            .map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
        match &self.protocol {
            Protocol::Die(d) => d
                .validate()
                .map_err(|e| anyhow::anyhow!("{origin}: protocol.die.{e}"))?,
        }
        self.solver.validate().map_err(ctx)?;
        if let Ok(law) = self.law.build()
            && let Some(why) = self.solver.system().conflict(&*law)
        {
            bail!("{origin}: solver.{why}");
        }
        if self.output.distributions_every == 0 {
            bail!("{origin}: output.distributions_every = 0 is invalid: expected at least 1");
        }
        positive("output.bin_width", self.output.bin_width).map_err(ctx)?;
        Ok(())
    }
}
