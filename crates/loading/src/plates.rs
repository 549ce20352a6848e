//! Single-sphere protocols: a sphere between two rigid plates (physics.md 5.2), a sphere
//! squeezed equally by six rigid planes, a cube closing on it (5.3), and two spheres stacked
//! between two plates (the closed form of two Hertz spheres in series with two plates).
//!
//! Units are dimensionless: R = 1, E = 1, so forces come out as P/(E R^2) and lengths as
//! multiples of R. Each plate moves towards the centre by d in `steps` equal increments up
//! to `d_max`; each increment starts from the previous equilibrium.

use grainpress_contact::ContactLaw;
use grainpress_core::{Material, Real, Vec3};
use grainpress_geom::Wall;
use grainpress_model::{Other, Scene, System, SystemConfig};
use grainpress_solver::{LinearSolvers, Newton, Status};
use serde::Serialize;

/// The arrangement of planes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Enclosure {
    /// Two parallel plates normal to z.
    TwoPlates,
    /// Six planes, a cube.
    Box,
    /// Two equal spheres stacked on the z axis between two plates (three contacts in
    /// series: plate-sphere, sphere-sphere, sphere-plate).
    StackedPair,
}

/// One recorded increment.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct PlateRecord {
    /// Displacement of each plate towards the centre, over R.
    pub d_over_r: Real,
    /// Force on one plate over E R^2.
    pub force_over_er2: Real,
    /// Contact radius on that plate over R.
    pub contact_radius_over_r: Real,
    /// Newton iterations for this increment.
    pub newton_iters: usize,
}

/// The result: records up to the last converged increment, and why it stopped if early.
#[derive(Clone, Debug, Serialize)]
pub struct PlateRun {
    /// Converged increments.
    pub records: Vec<PlateRecord>,
    /// Set when an increment could not be solved even after cutting it: (d/R, status).
    pub stopped: Option<(Real, Status)>,
}

fn walls(enclosure: Enclosure, d: Real) -> Vec<Wall> {
    let s = if enclosure == Enclosure::StackedPair {
        2.0 - d
    } else {
        1.0 - d
    };
    let mut w = vec![
        Wall::plane("bottom", Vec3::new(0.0, 0.0, -s), Vec3::z()),
        Wall::plane("top", Vec3::new(0.0, 0.0, s), -Vec3::z()),
    ];
    if enclosure == Enclosure::Box {
        w.extend([
            Wall::plane("x0", Vec3::new(-s, 0.0, 0.0), Vec3::x()),
            Wall::plane("x1", Vec3::new(s, 0.0, 0.0), -Vec3::x()),
            Wall::plane("y0", Vec3::new(0.0, -s, 0.0), Vec3::y()),
            Wall::plane("y1", Vec3::new(0.0, s, 0.0), -Vec3::y()),
        ]);
    }
    w
}

/// Runs the protocol for a law and a Poisson ratio, up to `d_max` (over R) in `steps`.
/// An increment that fails is halved up to `max_cuts` times.
#[allow(clippy::too_many_arguments)]
pub fn run(
    law: Box<dyn ContactLaw>,
    poisson_ratio: Real,
    enclosure: Enclosure,
    d_max: Real,
    steps: usize,
    config: SystemConfig,
    newton: &Newton,
    linear: &mut LinearSolvers,
) -> PlateRun {
    let material = Material {
        young_modulus: 1.0,
        poisson_ratio,
    };
    let centers = match enclosure {
        Enclosure::StackedPair => vec![Vec3::new(0.0, 0.0, -1.0), Vec3::new(0.0, 0.0, 1.0)],
        Enclosure::TwoPlates | Enclosure::Box => vec![Vec3::zeros()],
    };
    let n = centers.len();
    let scene = Scene {
        centers,
        radii: vec![1.0; n],
        materials: vec![material; n],
        walls: walls(enclosure, 0.0),
    };
    let mut sys = System::new(scene, law, config);
    let mut out = PlateRun {
        records: Vec::with_capacity(steps),
        stopped: None,
    };
    let mut d_done = 0.0;
    for k in 1..=steps {
        let d_target = d_max * k as Real / steps as Real;
        let mut iters = 0;
        let mut cuts = 0u32;
        let saved = sys.save_state();
        'attempt: loop {
            let parts = 1usize << cuts;
            sys.restore_state(&saved);
            for p in 1..=parts {
                let d = d_done + (d_target - d_done) * p as Real / parts as Real;
                sys.scene.walls = walls(enclosure, d);
                let rep = sys.solve(newton, linear);
                iters += rep.iterations;
                if !rep.outcome.converged() {
                    cuts += 1;
                    if cuts > 6 {
                        sys.restore_state(&saved);
                        sys.scene.walls = walls(enclosure, d_done);
                        out.stopped = Some((d, rep.outcome.status));
                        return out;
                    }
                    continue 'attempt;
                }
            }
            break;
        }
        d_done = d_target;
        let top = sys.scene.wall_index("top").expect("top plate") as u32;
        let (force, radius) = sys
            .contact_states()
            .iter()
            .filter(|c| c.other == Other::Wall(top))
            .fold((0.0_f64, 0.0_f64), |(f, a), c| {
                (f + c.force, a.max(c.radius))
            });
        out.records.push(PlateRecord {
            d_over_r: d_target,
            force_over_er2: force,
            contact_radius_over_r: radius,
            newton_iters: iters,
        });
    }
    out
}
