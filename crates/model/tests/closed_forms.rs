//! The equilibrium solver against closed forms of Hertz theory (physics.md 3, 5.2), and the
//! assembled tangent against finite differences.

use grainpress_contact::{ContactLaw, ContactPair, Counterpart, Particle, hertz_coefficient};
use grainpress_core::{Material, Real, Vec3};
use grainpress_geom::Wall;
use grainpress_law_hertz::Hertz;
use grainpress_model::{Scene, System, SystemConfig};
use grainpress_solver::{Backtracking, LinearSolvers, Newton, Problem};

const R: Real = 1.25e-4;
const MAT: Material = Material {
    young_modulus: 7e9,
    poisson_ratio: 0.35,
};

fn scene(centers: Vec<Vec3>, walls: Vec<Wall>) -> Scene {
    let n = centers.len();
    Scene {
        centers,
        radii: vec![R; n],
        materials: vec![MAT; n],
        walls,
    }
}

fn nh_wall() -> Real {
    hertz_coefficient(&ContactPair::new(
        Particle {
            radius: R,
            material: MAT,
        },
        Counterpart::Plane,
    ))
}

fn nh_pair() -> Real {
    let p = Particle {
        radius: R,
        material: MAT,
    };
    hertz_coefficient(&ContactPair::new(p, Counterpart::Particle(p)))
}

fn solve(sys: &mut System) -> grainpress_model::SolveReport {
    let rep = sys.solve(
        &Newton::<Backtracking>::default(),
        &mut LinearSolvers::default(),
    );
    assert!(rep.outcome.converged(), "{:?}", rep.outcome);
    rep
}

fn wall_force(sys: &System, name: &str) -> Real {
    let w = sys.scene.wall_index(name).unwrap() as u32;
    sys.contact_states()
        .iter()
        .filter(|c| c.other == grainpress_model::Other::Wall(w))
        .map(|c| c.force)
        .sum()
}

#[test]
fn sphere_between_two_plates_follows_hertz() {
    for d in [1e-4 * R, 1e-2 * R, 0.1 * R] {
        let walls = vec![
            Wall::plane("bottom", Vec3::new(0.0, 0.0, d), Vec3::z()),
            Wall::plane("top", Vec3::new(0.0, 0.0, 2.0 * R - d), -Vec3::z()),
        ];
        // Start off-centre: the solver must bring it back. At d/R = 1e-4 the force is
        // 1e-6 E* R^2, so the default floor (1e-12 E* R^2) would allow a 1e-6 relative
        // error; lower it so the relative tolerance governs what is checked.
        let mut config = SystemConfig::default();
        config.tolerance.absolute = 1e-20;
        let mut sys = System::new(
            scene(vec![Vec3::new(0.0, 0.0, R + 0.3 * d)], walls),
            Box::new(Hertz),
            config,
        );
        solve(&mut sys);
        let p = wall_force(&sys, "top");
        let expect = nh_wall() * d.powf(1.5);
        assert!(
            (p - expect).abs() <= 1e-8 * expect,
            "d/R = {}: {p} vs {expect}",
            d / R
        );
        assert!((wall_force(&sys, "bottom") - p).abs() <= 1e-8 * p);
    }
}

#[test]
fn two_spheres_stacked_between_plates() {
    // Three Hertz contacts in series carry one force P: D = 2 (P/nHw)^(2/3) + (P/nHp)^(2/3).
    let total = 0.02 * R;
    let walls = vec![
        Wall::plane("bottom", Vec3::zeros(), Vec3::z()),
        Wall::plane("top", Vec3::new(0.0, 0.0, 4.0 * R - total), -Vec3::z()),
    ];
    let centers = vec![Vec3::new(0.0, 0.0, R), Vec3::new(0.0, 0.0, 3.0 * R - total)];
    let mut sys = System::new(
        scene(centers, walls),
        Box::new(Hertz),
        SystemConfig::default(),
    );
    solve(&mut sys);
    let c = 2.0 * nh_wall().powf(-2.0 / 3.0) + nh_pair().powf(-2.0 / 3.0);
    let expect = (total / c).powf(1.5);
    let p = wall_force(&sys, "top");
    assert!((p - expect).abs() <= 1e-8 * expect, "{p} vs {expect}");
}

#[test]
fn simple_cubic_lattice_under_equal_compression_on_six_walls() {
    let n = 4;
    let delta = 0.01 * R;
    let side = 2.0 * R * n as Real;
    let walls = vec![
        Wall::plane("x0", Vec3::new(delta, 0.0, 0.0), Vec3::x()),
        Wall::plane("x1", Vec3::new(side - delta, 0.0, 0.0), -Vec3::x()),
        Wall::plane("y0", Vec3::new(0.0, delta, 0.0), Vec3::y()),
        Wall::plane("y1", Vec3::new(0.0, side - delta, 0.0), -Vec3::y()),
        Wall::plane("z0", Vec3::new(0.0, 0.0, delta), Vec3::z()),
        Wall::plane("z1", Vec3::new(0.0, 0.0, side - delta), -Vec3::z()),
    ];
    let mut centers = vec![];
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                // Perturbed lattice positions: the solver has to find the symmetric state.
                let jitter = 1e-3 * R * ((i * 7 + j * 3 + k) as Real).sin();
                centers.push(Vec3::new(
                    R * (2 * i + 1) as Real + jitter,
                    R * (2 * j + 1) as Real - jitter,
                    R * (2 * k + 1) as Real + 0.5 * jitter,
                ));
            }
        }
    }
    let mut sys = System::new(
        scene(centers, walls),
        Box::new(Hertz),
        SystemConfig::default(),
    );
    let rep = solve(&mut sys);
    // Each line of n spheres: 2 delta = 2 (P/nHw)^(2/3) + (n-1) (P/nHp)^(2/3).
    let c = 2.0 * nh_wall().powf(-2.0 / 3.0) + (n - 1) as Real * nh_pair().powf(-2.0 / 3.0);
    let p = (2.0 * delta / c).powf(1.5);
    for w in ["x0", "x1", "y0", "y1", "z0", "z1"] {
        let f = wall_force(&sys, w);
        let expect = (n * n) as Real * p;
        assert!(
            (f - expect).abs() <= 1e-7 * expect,
            "wall {w}: {f} vs {expect}"
        );
    }
    assert!(rep.iterations < 30, "{} iterations", rep.iterations);
}

#[test]
fn assembled_tangent_matches_central_differences() {
    // A cluster with overlaps against a plane and a cylinder.
    let centers = vec![
        Vec3::new(0.0, 0.0, 0.98 * R),
        Vec3::new(1.9 * R, 0.1 * R, 0.995 * R),
        Vec3::new(0.9 * R, 1.6 * R, 1.1 * R),
        Vec3::new(1.0 * R, 0.5 * R, 2.6 * R),
    ];
    let walls = vec![
        Wall::plane("bottom", Vec3::zeros(), Vec3::z()),
        Wall::cylinder_inside("die", 2.85 * R),
    ];
    let sys = System::new(
        scene(centers, walls),
        Box::new(Hertz),
        SystemConfig::default(),
    );
    let mut p = sys.problem();
    let u0 = sys.unknowns();
    let n = u0.len();
    let pat = p.pattern();
    let mut r = vec![0.0; n];
    let mut jac = vec![0.0; pat.nnz()];
    p.evaluate(&u0, &mut r, Some(&mut jac));
    assert!(r.iter().any(|v| v.abs() > 0.0));
    let eps = 1e-7 * R;
    let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
    let scale = jac.iter().fold(0.0, |m: Real, v| m.max(v.abs()));
    for col in 0..n {
        let mut u = u0.clone();
        u[col] += eps;
        p.evaluate(&u, &mut rp, None);
        u[col] -= 2.0 * eps;
        p.evaluate(&u, &mut rm, None);
        for row in col..n {
            let fd = (rp[row] - rm[row]) / (2.0 * eps);
            let an = pat.find(row, col).map_or(0.0, |k| jac[k]);
            assert!(
                (fd - an).abs() <= 1e-6 * scale,
                "({row},{col}): fd {fd} vs {an}"
            );
        }
    }
    let _ = Hertz.name();
}
