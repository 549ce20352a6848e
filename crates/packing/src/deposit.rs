//! The deposition loop: draw radii, drop spheres one at a time, settle, freeze.

use grainpress_core::{Real, Vec3};
use grainpress_geom::{FrozenSpheres, Wall};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::PackingError;
use crate::config::DepositionConfig;
use crate::radii::sample_radii;
use crate::roll::{Rest, Roller};

/// Counters of a deposition run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DepositionStats {
    /// Spheres resting on the floor.
    pub on_floor: usize,
    /// Spheres resting on three or more supports.
    pub on_supports: usize,
    /// Of those, spheres with the die wall among their supports.
    pub wall_supported: usize,
    /// Spheres frozen because they reached the rolling-event cap (overlap-free, possibly
    /// unstable). Zero for a healthy run.
    pub capped: usize,
    /// Spheres frozen because their contact set was degenerate (no valid descent and no
    /// stable support). Zero for a healthy run.
    pub stuck: usize,
    /// Unstable equilibria (a centre exactly above a support) left along a fixed direction.
    pub perturbed: usize,
    /// Sphere-wall rolling paths cut short by a degenerate geometry (diagnostic).
    pub degenerate_paths: usize,
    /// Largest number of rolling events (fall, roll or release segments) used by one sphere.
    pub max_rolling_events: usize,
    /// Total number of rolling events.
    pub total_rolling_events: u64,
}

/// A deposited bed in a die of radius `die_radius` around the z axis, floor at `z = 0`.
#[derive(Clone, Debug, PartialEq)]
pub struct Packing {
    /// Sphere centres in metres, in deposition order.
    pub centers: Vec<Vec3>,
    /// Sphere radii in metres.
    pub radii: Vec<Real>,
    /// Die radius in metres.
    pub die_radius: Real,
    /// What happened during deposition.
    pub stats: DepositionStats,
}

impl Packing {
    /// Height `H0 = max(z + r)` of the bed (0 when empty).
    pub fn height(&self) -> Real {
        crate::analysis::bed_height(&self.centers, &self.radii)
    }

    /// Relative density `sum(4/3 pi r^3) / (pi R_d^2 H0)` of section 5.1 of physics.md.
    pub fn relative_density(&self) -> Real {
        crate::analysis::relative_density(&self.radii, self.die_radius, self.height())
    }

    /// The walls of the deposition: `floor` (plane z = 0) and `die` (cylinder).
    pub fn walls(&self) -> Vec<Wall> {
        deposition_walls(self.die_radius)
    }
}

fn deposition_walls(die_radius: Real) -> Vec<Wall> {
    vec![
        Wall::plane("floor", Vec3::zeros(), Vec3::z()),
        Wall::cylinder_inside("die", die_radius),
    ]
}

/// Deposits a bed per section 7 of physics.md (see [`crate::roll`] for the rolling rules).
pub fn deposit(cfg: &DepositionConfig) -> Result<Packing, PackingError> {
    let dist = cfg.validate()?;
    let _span = tracing::info_span!("deposit", count = cfg.count, seed = cfg.seed).entered();
    let mut radius_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    radius_rng.set_stream(0);
    let radii = sample_radii(&dist, cfg.count, cfg.die_radius, &mut radius_rng)?;
    let mut drop_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    drop_rng.set_stream(1);

    let mut frozen = FrozenSpheres::new(deposition_walls(cfg.die_radius));
    let mut roller = Roller::new(cfg.die_radius, cfg.max_rolling_events);
    let mut stats = DepositionStats::default();
    let report_every = (cfg.count / 10).max(1);
    for (i, &r) in radii.iter().enumerate() {
        // Uniform over the disc of centres that fit in the die.
        let reach = cfg.die_radius - r;
        let rho = reach * drop_rng.random::<Real>().sqrt();
        let phi = std::f64::consts::TAU * drop_rng.random::<Real>();
        let settled = roller.settle(&frozen, rho * phi.cos(), rho * phi.sin(), r);
        match settled.rest {
            Rest::Floor => stats.on_floor += 1,
            Rest::Supports { wall } => {
                stats.on_supports += 1;
                stats.wall_supported += usize::from(wall);
            }
            Rest::Capped => {
                stats.capped += 1;
                tracing::warn!(
                    sphere = i,
                    "rolling-event cap reached; sphere frozen in place"
                );
            }
            Rest::Stuck => {
                stats.stuck += 1;
                tracing::warn!(sphere = i, "degenerate contact set; sphere frozen in place");
            }
        }
        stats.perturbed += settled.perturbed;
        stats.max_rolling_events = stats.max_rolling_events.max(settled.events);
        stats.total_rolling_events += settled.events as u64;
        frozen
            .insert(settled.center, r)
            .map_err(|e| PackingError::Geometry {
                sphere: i,
                source: e,
            })?;
        if (i + 1) % report_every == 0 {
            tracing::info!(
                deposited = i + 1,
                of = cfg.count,
                height = frozen.top(),
                "deposition progress"
            );
        }
    }
    stats.degenerate_paths = roller.degenerate_paths;
    tracing::info!(?stats, "deposition done");
    Ok(Packing {
        centers: frozen.centers().to_vec(),
        radii,
        die_radius: cfg.die_radius,
        stats,
    })
}
