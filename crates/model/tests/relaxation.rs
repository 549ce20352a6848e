//! The FIRE relaxation that runs before Newton for pairwise laws: it must relax an
//! unloaded bed by itself, relax a loaded one to the tolerance by itself (the default) or,
//! with a hand-over level, hand it to Newton close enough for a few quadratic iterations,
//! and reach the same equilibrium as Newton alone.

use grainpress_core::{Material, Real, Vec3};
use grainpress_geom::Wall;
use grainpress_law_hertz::Hertz;
use grainpress_model::{RelaxConfig, Scene, SolveReport, System, SystemConfig};
use grainpress_solver::{Backtracking, LinearSolvers, Newton, NewtonConfig, Status};

const R: Real = 1.25e-4;
const MAT: Material = Material {
    young_modulus: 7e9,
    poisson_ratio: 0.35,
};

fn system(centers: Vec<Vec3>, walls: Vec<Wall>, relax: RelaxConfig) -> System {
    let n = centers.len();
    let scene = Scene {
        centers,
        radii: vec![R; n],
        materials: vec![MAT; n],
        walls,
    };
    let config = SystemConfig {
        relax,
        ..Default::default()
    };
    System::new(scene, Box::new(Hertz), config)
}

fn solve(sys: &mut System) -> SolveReport {
    let rep = sys.solve(
        &Newton::<Backtracking>::default(),
        &mut LinearSolvers::default(),
    );
    assert!(rep.outcome.converged(), "{:?}", rep.outcome);
    rep
}

fn off() -> RelaxConfig {
    RelaxConfig {
        max_iterations: 0,
        ..Default::default()
    }
}

/// Overlaps of every pair, in radii.
fn worst_overlap(sys: &System) -> Real {
    let c = &sys.scene.centers;
    let mut worst: Real = 0.0;
    for i in 0..c.len() {
        for j in i + 1..c.len() {
            worst = worst.max((2.0 * R - (c[i] - c[j]).norm()) / R);
        }
    }
    worst
}

#[test]
fn an_unloaded_cluster_is_relaxed_without_newton() {
    // Five spheres overlapping by up to 5 % of a radius, nothing holding them: the only
    // equilibria are overlap-free (zero-energy modes everywhere), where Newton alone needs
    // damping and trust-region cuts.
    let centers = vec![
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(1.95 * R, 0.0, 0.0),
        Vec3::new(3.9 * R, 0.1 * R, 0.0),
        Vec3::new(1.0 * R, 1.7 * R, 0.0),
        Vec3::new(1.0 * R, 0.6 * R, 1.6 * R),
    ];
    let mut sys = system(centers, vec![], RelaxConfig::default());
    let rep = solve(&mut sys);
    assert_eq!(rep.iterations, 0, "Newton was needed: {rep:?}");
    assert!(rep.relax_iterations > 0);
    // The absolute floor, 1e-12 E* R^2, is an overlap of about 1e-8 R for Hertz.
    assert!(worst_overlap(&sys) < 1e-7, "{}", worst_overlap(&sys));
}

/// Six planes bounding the cube |x|, |y|, |z| <= `half`, facing in.
fn box_walls(half: Real) -> Vec<Wall> {
    vec![
        Wall::plane("x-", Vec3::new(-half, 0.0, 0.0), Vec3::x()),
        Wall::plane("x+", Vec3::new(half, 0.0, 0.0), -Vec3::x()),
        Wall::plane("y-", Vec3::new(0.0, -half, 0.0), Vec3::y()),
        Wall::plane("y+", Vec3::new(0.0, half, 0.0), -Vec3::y()),
        Wall::plane("z-", Vec3::new(0.0, 0.0, -half), Vec3::z()),
        Wall::plane("z+", Vec3::new(0.0, 0.0, half), -Vec3::z()),
    ]
}

/// Eight spheres in a 2x2x2 simple-cubic block squeezed by six planes, started off their
/// places: a loaded equilibrium, unique, with every wall contact carrying the same force.
fn block(relax: RelaxConfig) -> (System, SolveReport) {
    let d = 0.02 * R;
    let half = 2.0 * R - d;
    let mut centers = Vec::new();
    for (k, (a, b, c)) in [
        (-1.0, -1.0, -1.0),
        (1.0, -1.0, -1.0),
        (-1.0, 1.0, -1.0),
        (1.0, 1.0, -1.0),
        (-1.0, -1.0, 1.0),
        (1.0, -1.0, 1.0),
        (-1.0, 1.0, 1.0),
        (1.0, 1.0, 1.0),
    ]
    .into_iter()
    .enumerate()
    {
        let wobble = 0.01 * R * ((k as Real * 1.7).sin());
        centers.push(Vec3::new(
            a * R + wobble,
            b * R - wobble,
            c * R + 0.5 * wobble,
        ));
    }
    let walls = box_walls(half);
    let mut sys = system(centers, walls, relax);
    let rep = solve(&mut sys);
    (sys, rep)
}

#[test]
fn a_loaded_block_is_handed_to_newton_and_matches_newton_alone() {
    let (with, rep) = block(RelaxConfig {
        handover: 1e-5,
        ..Default::default()
    });
    let (without, rep0) = block(off());
    assert!(rep.relax_iterations > 0 && rep0.relax_iterations == 0);
    // Handed over inside Newton's quadratic range: a few iterations at most.
    assert!(rep.iterations <= 6, "{rep:?}");
    for (a, b) in with.scene.centers.iter().zip(&without.scene.centers) {
        assert!((a - b).norm() <= 1e-12 * R, "{a} vs {b}");
    }
    // By symmetry all 24 wall contacts carry one force and all 12 pair contacts another.
    let states = with.contact_states();
    let wall: Vec<Real> = states
        .iter()
        .filter(|c| matches!(c.other, grainpress_model::Other::Wall(_)))
        .map(|c| c.force)
        .collect();
    assert_eq!((wall.len(), states.len() - wall.len()), (24, 12));
    for f in &wall {
        assert!((f - wall[0]).abs() <= 1e-8 * wall[0], "{f} vs {}", wall[0]);
    }
}

#[test]
fn a_loaded_block_is_relaxed_to_the_tolerance_without_newton() {
    let (with, rep) = block(RelaxConfig::default());
    let (without, _) = block(off());
    assert_eq!(rep.iterations, 0, "Newton was needed: {rep:?}");
    assert!(rep.relax_iterations > 0, "{rep:?}");
    // Balanced to the tolerance, 1e-8 of the mean contact force (Newton alone lands far
    // inside it), in a block whose stiffest contact holds it within a few 1e-9 of a radius.
    let e = rep.outcome.final_error();
    assert!(e <= 1.0, "{e}");
    let moved = with
        .scene
        .centers
        .iter()
        .zip(&without.scene.centers)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, Real::max);
    assert!(moved <= 1e-8 * R && moved > 0.0, "{moved}");
}

/// 27 spheres in a 3x3x3 block squeezed by six planes, each pushed off its place by a
/// pseudo-random amount up to `jumble` radii, relaxed by at most `relax_iterations`.
fn jumbled_block(jumble: Real, relax_iterations: usize) -> System {
    jumbled_block_with(
        jumble,
        RelaxConfig {
            max_iterations: relax_iterations,
            window: relax_iterations,
            ..Default::default()
        },
    )
}

/// [`jumbled_block`] with any relaxation settings.
fn jumbled_block_with(jumble: Real, relax: RelaxConfig) -> System {
    let half = 3.0 * R - 0.05 * R;
    let mut centers = Vec::new();
    let mut k = 0.0;
    for a in [-2.0, 0.0, 2.0] {
        for b in [-2.0, 0.0, 2.0] {
            for c in [-2.0, 0.0, 2.0] {
                k += 1.0;
                let w = |f: Real| jumble * R * (k * f).sin();
                centers.push(Vec3::new(a * R + w(1.3), b * R + w(2.9), c * R + w(4.1)));
            }
        }
    }
    let walls = box_walls(half);
    system(centers, walls, relax)
}

fn newton(max_iterations: usize) -> Newton<Backtracking> {
    Newton::new(
        NewtonConfig {
            max_iterations,
            ..Default::default()
        },
        Backtracking::default(),
    )
}

/// The largest force imbalance over the mean contact force.
fn imbalance_ratio(sys: &System) -> Real {
    let states = sys.contact_states();
    let mean = states.iter().map(|c| c.force).sum::<Real>() / states.len() as Real;
    let worst = sys
        .imbalance()
        .iter()
        .map(|f| f.norm())
        .fold(0.0, Real::max);
    worst / mean
}

#[test]
fn an_unconverged_solve_ends_in_its_state_of_least_error() {
    // Budgets far too small for these jumbled blocks: FIRE, then a few Newton iterations
    // from far off balance, which may raise the largest imbalance while lowering the energy.
    let mut went_back = 0;
    for jumble in [0.1, 0.2, 0.3, 0.4] {
        for fire in [20, 50, 100] {
            let mut after_fire = jumbled_block(jumble, fire);
            let fire_only = after_fire.solve(&newton(0), &mut LinearSolvers::default());
            let mut sys = jumbled_block(jumble, fire);
            let rep = sys.solve(&newton(3), &mut LinearSolvers::default());
            if rep.outcome.converged() {
                continue;
            }
            let e = rep.outcome.final_error();
            assert!(
                e <= fire_only.outcome.final_error(),
                "jumble {jumble}, FIRE {fire}: {e} after Newton, {} after FIRE",
                fire_only.outcome.final_error()
            );
            // Going back appends the error of the state gone back to after Newton's.
            went_back += usize::from(rep.outcome.errors.len() > rep.iterations + 1);
        }
    }
    assert!(went_back > 0, "no solve went back to an earlier state");
}

#[test]
fn newton_can_be_kept_for_beds_left_near_balance() {
    // With `newton_far` off, a block that FIRE's budget left far from balance (above
    // `restart_ratio` of the mean contact force) ends unconverged in FIRE's state, without a
    // Newton iteration; one left nearer balance gets Newton's iterations and converges.
    let restart_ratio = RelaxConfig::default().restart_ratio;
    let (mut far, mut near) = (0, 0);
    for jumble in [0.1, 0.2, 0.3, 0.4] {
        for fire in [20, 50, 100, 200, 400, 800, 1600, 3200] {
            let relax = RelaxConfig {
                max_iterations: fire,
                window: fire,
                newton_far: false,
                ..Default::default()
            };
            let mut after_fire = jumbled_block_with(
                jumble,
                RelaxConfig {
                    newton_far: true,
                    ..relax
                },
            );
            let fire_only = after_fire.solve(&newton(0), &mut LinearSolvers::default());
            let ratio = imbalance_ratio(&after_fire);
            // Clear of the boundary, where the two measures of the mean force may differ.
            if fire_only.outcome.converged() || (0.5..2.0).contains(&(ratio / restart_ratio)) {
                continue;
            }
            let mut sys = jumbled_block_with(jumble, relax);
            let rep = sys.solve(&newton(20), &mut LinearSolvers::default());
            let case = format!("jumble {jumble}, FIRE {fire}, ratio {ratio:e}: {rep:?}");
            if ratio > restart_ratio {
                assert_eq!(rep.iterations, 0, "{case}");
                assert_eq!(rep.outcome.status, Status::MaxIterations, "{case}");
                assert_eq!(
                    rep.outcome.final_error(),
                    fire_only.outcome.final_error(),
                    "{case}"
                );
                assert_eq!(sys.scene.centers, after_fire.scene.centers, "{case}");
                far += 1;
            } else {
                assert!(rep.iterations > 0 && rep.outcome.converged(), "{case}");
                near += 1;
            }
        }
    }
    assert!(far > 0 && near > 0, "far {far}, near {near}");
}
