//! The coupled nonlocal equations (physics.md 2, 4.4, 5.2): closed forms, tangents against
//! finite differences, equivalence of the two forms, and the Hertz limit.

use grainpress_contact::{
    ContactLaw, ContactPair, Counterpart, NonlocalCoupling, NonlocalForm, Particle,
    hertz_coefficient,
};
use grainpress_core::{Material, Real, Vec3};
use grainpress_geom::Wall;
use grainpress_law_hertz::Hertz;
use grainpress_law_nonlocal::Nonlocal;
use grainpress_model::{Other, RelaxConfig, Scene, System, SystemConfig};
use grainpress_solver::{LinearSolvers, Newton, Problem};

const R: Real = 1.25e-4;

fn mat(nu: Real) -> Material {
    Material {
        young_modulus: 7e9,
        poisson_ratio: nu,
    }
}

fn wall_force(sys: &System, name: &str) -> Real {
    let w = sys.scene.wall_index(name).unwrap() as u32;
    sys.contact_states()
        .iter()
        .filter(|c| c.other == Other::Wall(w))
        .map(|c| c.force)
        .sum()
}

/// The scalar closed form of 5.2: P = nH (d + P (k(pi) + s(a/R)) / (E R))^(3/2), a = sqrt(R h).
fn plates_closed_form(law: &Nonlocal, nu: Real, d: Real) -> Real {
    let m = mat(nu);
    let p = Particle {
        radius: R,
        material: m,
    };
    let nh = hertz_coefficient(&ContactPair::new(p, Counterpart::Plane));
    let k_pi = law.cross(&p, -1.0).value;
    // Fixed point on h: h = d + P(h) (k + s(sqrt(R h)/R)) / (E R); a contraction for
    // these loads (the nonlocal correction is a few per cent of d).
    let mut h = d;
    for _ in 0..500 {
        let pf = nh * h.powf(1.5);
        let s = law.self_term(&p, (R * h).sqrt() / R).value;
        let next = d + pf * (k_pi + s) / (m.young_modulus * R);
        let done = (next - h).abs() <= 1e-15 * h;
        h = next;
        if done {
            break;
        }
    }
    nh * h.powf(1.5)
}

fn plates(d: Real, nu: Real, law: Box<dyn ContactLaw>) -> System {
    let walls = vec![
        Wall::plane("bottom", Vec3::new(0.0, 0.0, d), Vec3::z()),
        Wall::plane("top", Vec3::new(0.0, 0.0, 2.0 * R - d), -Vec3::z()),
    ];
    let scene = Scene {
        centers: vec![Vec3::new(0.0, 0.0, R)],
        radii: vec![R],
        materials: vec![mat(nu)],
        walls,
    };
    // At d/R = 1e-3 the force is 5e-5 E* R^2, where the default absolute floor (1e-12 E* R^2)
    // would allow 2e-8 relative: lower it so the 1e-8 checks are what the tolerance promises.
    let mut config = SystemConfig::default();
    config.tolerance.absolute = 1e-20;
    System::new(scene, law, config)
}

#[test]
fn sphere_between_plates_matches_the_closed_form() {
    for nu in [0.35, 0.45] {
        for d_over_r in [0.001, 0.01, 0.05, 0.1] {
            let d = d_over_r * R;
            let mut sys = plates(d, nu, Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 1.0)));
            let rep = sys.solve(&Newton::default(), &mut LinearSolvers::default());
            assert!(rep.outcome.converged(), "{:?}", rep.outcome);
            let p = wall_force(&sys, "top");
            let law = Nonlocal::new(NonlocalForm::SelfTerm, 1.0);
            let expect = plates_closed_form(&law, nu, d);
            assert!(
                (p - expect).abs() <= 1e-8 * expect,
                "nu {nu} d/R {d_over_r}: {p} vs {expect}"
            );
        }
    }
}

#[test]
fn nonlocal_plates_are_four_percent_stiffer_than_hertz_at_one_percent() {
    let d = 0.01 * R;
    let mut nl = plates(
        d,
        0.35,
        Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 1.0)),
    );
    let mut hz = plates(d, 0.35, Box::new(Hertz));
    solve_nonlocal_and_hertz(&mut nl, &mut hz);
    let excess = wall_force(&nl, "top") / wall_force(&hz, "top") - 1.0;
    assert!((excess - 0.040).abs() <= 0.005, "excess {excess}");
}

/// A small confined cluster: four spheres on a plane inside a cylinder under a lid.
fn cluster(law: Box<dyn ContactLaw>, lid: Real) -> System {
    let centers = vec![
        Vec3::new(0.0, 0.0, 0.98 * R),
        Vec3::new(1.9 * R, 0.1 * R, 0.995 * R),
        Vec3::new(0.9 * R, 1.6 * R, 1.01 * R),
        Vec3::new(1.0 * R, 0.5 * R, 2.55 * R),
    ];
    let walls = vec![
        Wall::plane("bottom", Vec3::zeros(), Vec3::z()),
        Wall::cylinder_inside("die", 2.85 * R),
        Wall::plane("lid", Vec3::new(0.0, 0.0, lid), -Vec3::z()),
    ];
    let materials = vec![mat(0.35), mat(0.45), mat(0.35), mat(0.4)];
    let scene = Scene {
        centers,
        radii: vec![R, 1.1 * R, 0.9 * R, R],
        materials,
        walls,
    };
    wide_margin_system(scene, law)
}

fn check_tangent(sys: &System) {
    let mut p = sys.problem();
    let n = p.len();
    let pat = p.pattern();
    // Perturb gammas away from zero so every term is active.
    let mut u0 = sys.unknowns();
    for (k, v) in u0[3 * sys.scene.len()..].iter_mut().enumerate() {
        *v = 1e-3 * R * (1.0 + (k as Real).sin());
    }
    let mut r = vec![0.0; n];
    let mut jac = vec![0.0; pat.nnz()];
    p.evaluate(&u0, &mut r, Some(&mut jac));
    let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
    let scale = jac.iter().fold(0.0, |m: Real, v| m.max(v.abs()));
    for col in 0..n {
        let eps = 1e-7 * R;
        let mut u = u0.clone();
        u[col] += eps;
        p.evaluate(&u, &mut rp, None);
        u[col] -= 2.0 * eps;
        p.evaluate(&u, &mut rm, None);
        for row in 0..n {
            let fd = (rp[row] - rm[row]) / (2.0 * eps);
            let an = pat.find(row, col).map_or(0.0, |k| jac[k]);
            assert!(
                (fd - an).abs() <= 1e-6 * scale,
                "({row},{col}): fd {fd} vs analytic {an}"
            );
        }
    }
}

#[test]
fn tangents_match_central_differences_in_both_forms() {
    for form in [NonlocalForm::SelfTerm, NonlocalForm::Paper] {
        let sys = cluster(Box::new(Nonlocal::new(form, 1.0)), 3.5 * R);
        assert!(sys.contacts().len() >= 8, "{}", sys.contacts().len());
        check_tangent(&sys);
    }
}

/// A 2x2x2 simple-cubic cell of mixed materials, jittered, squeezed by six planes.
fn boxed(law: Box<dyn ContactLaw>) -> System {
    wide_margin_system(boxed_scene(), law)
}

fn boxed_scene() -> Scene {
    let delta = 0.02 * R;
    let side = 4.0 * R;
    let walls = vec![
        Wall::plane("x0", Vec3::new(delta, 0.0, 0.0), Vec3::x()),
        Wall::plane("x1", Vec3::new(side - delta, 0.0, 0.0), -Vec3::x()),
        Wall::plane("y0", Vec3::new(0.0, delta, 0.0), Vec3::y()),
        Wall::plane("y1", Vec3::new(0.0, side - delta, 0.0), -Vec3::y()),
        Wall::plane("bottom", Vec3::new(0.0, 0.0, delta), Vec3::z()),
        Wall::plane("lid", Vec3::new(0.0, 0.0, side - 1.5 * delta), -Vec3::z()),
    ];
    let mut centers = vec![];
    let mut materials = vec![];
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                let jitter = 2e-3 * R * ((i * 5 + j * 3 + k) as Real).cos();
                centers.push(Vec3::new(
                    R * (2 * i + 1) as Real + jitter,
                    R * (2 * j + 1) as Real - jitter,
                    R * (2 * k + 1) as Real,
                ));
                materials.push(mat(if (i + j + k) % 2 == 0 { 0.35 } else { 0.45 }));
            }
        }
    }
    Scene {
        centers,
        radii: vec![R; 8],
        materials,
        walls,
    }
}

#[test]
fn newton_far_is_a_pairwise_setting() {
    // A per-particle law's solve far from balance starts with Newton at held gammas: its
    // system warns, ignores `newton_far = false` and solves as without it.
    let config = |newton_far| SystemConfig {
        neighbour_margin: 0.5,
        relax: RelaxConfig {
            max_iterations: 10,
            newton_far,
            ..Default::default()
        },
        ..Default::default()
    };
    let nonlocal = || Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 1.0));
    let why = config(false).conflict(&*nonlocal()).unwrap();
    assert!(
        why.starts_with("relax.newton_far = false is invalid"),
        "{why}"
    );
    assert_eq!(config(true).conflict(&*nonlocal()), None);
    assert_eq!(config(false).conflict(&Hertz), None);
    let solve = |law: Box<dyn ContactLaw>, newton_far| {
        let mut s = System::new(boxed_scene(), law, config(newton_far));
        let rep = s.solve(&Newton::default(), &mut LinearSolvers::default());
        (rep.outcome.converged(), rep.iterations, s.scene.centers)
    };
    // Ten FIRE iterations leave this cell far from balance: Hertz then skips Newton.
    let (converged, newton, _) = solve(Box::new(Hertz), false);
    assert!(!converged && newton == 0, "{converged} {newton}");
    let kept = solve(nonlocal(), true);
    assert!(kept.0 && kept.1 > 0, "{} {}", kept.0, kept.1);
    assert_eq!(solve(nonlocal(), false), kept);
}

#[test]
fn both_forms_reach_the_same_equilibrium() {
    let solve = |form| {
        let mut s = boxed(Box::new(Nonlocal::new(form, 1.0)));
        let rep = s.solve(&Newton::default(), &mut LinearSolvers::default());
        assert!(rep.outcome.converged(), "{form:?}: {:?}", rep.outcome);
        s
    };
    let a = solve(NonlocalForm::SelfTerm);
    let b = solve(NonlocalForm::Paper);
    let (fa, fb) = (wall_force(&a, "lid"), wall_force(&b, "lid"));
    assert!(fa > 0.0);
    assert!((fa - fb).abs() <= 1e-7 * fa, "{fa} vs {fb}");
    for (x, y) in a.scene.centers.iter().zip(&b.scene.centers) {
        assert!((x - y).norm() <= 1e-9 * R);
    }
}

#[test]
fn zero_scale_reproduces_hertz() {
    let mut a = boxed(Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 0.0)));
    let mut b = boxed(Box::new(Hertz));
    solve_nonlocal_and_hertz(&mut a, &mut b);
    let (fa, fb) = (wall_force(&a, "lid"), wall_force(&b, "lid"));
    assert!(fb > 0.0);
    assert!((fa - fb).abs() <= 1e-10 * fb, "{fa} vs {fb}");
    for (x, y) in a.scene.centers.iter().zip(&b.scene.centers) {
        assert!((x - y).norm() <= 1e-10 * R);
    }
}

/// Solves a nonlocal system (LU) and a Hertz one (Cholesky), both to convergence.
fn solve_nonlocal_and_hertz(nonlocal: &mut System, hertz: &mut System) {
    let nl = nonlocal.solve(&Newton::default(), &mut LinearSolvers::default());
    assert!(nl.outcome.converged(), "nonlocal: {:?}", nl.outcome.status);
    let hz = hertz.solve(&Newton::default(), &mut LinearSolvers::default());
    assert!(hz.outcome.converged(), "hertz: {:?}", hz.outcome.status);
}

/// A system whose neighbour list holds every pair within half a radius.
fn wide_margin_system(scene: Scene, law: Box<dyn ContactLaw>) -> System {
    System::new(
        scene,
        law,
        SystemConfig {
            neighbour_margin: 0.5,
            ..Default::default()
        },
    )
}

/// Checks the gamma weights of relaxation's check against the exact right-hand side of
/// (2b) at the scene's state (gammas set to a pattern of small shifts), in both forms;
/// returns the candidates the check skipped (too far open for any gamma to close them).
fn weights_against_the_exact_right_hand_side(scene: &Scene) -> usize {
    use grainpress_geom::NeighbourSearch;
    use grainpress_model::ContactList;
    use grainpress_model::nonlocal::{GammaWeights, NonlocalLayout};
    let mut skipped = 0;
    for form in [NonlocalForm::SelfTerm, NonlocalForm::Paper] {
        let law = Nonlocal::new(form, 1.0);
        let list = ContactList::build(scene, &mut NeighbourSearch::new(), 0.5 * R);
        let layout = NonlocalLayout::new(scene.len(), &list);
        let n3 = 3 * scene.len();
        let mut u: Vec<Real> = scene.centers.iter().flat_map(|x| [x.x, x.y, x.z]).collect();
        u.extend((0..list.len()).map(|k| 1e-3 * R * (1.0 + (k as Real).sin())));
        let kappa = scene.force_scale() / scene.mean_radius();
        let mut r = vec![0.0; u.len()];
        let mut w = GammaWeights::default();
        layout.residual(scene, &law, &law, &list, kappa, &u, &mut r, Some(&mut w));
        let h_geom = |ct: &grainpress_model::Contact| {
            let i = ct.i as usize;
            match ct.other {
                Other::Particle(j) => {
                    scene.radii[i] + scene.radii[j as usize]
                        - (scene.centers[i] - scene.centers[j as usize]).norm()
                }
                Other::Wall(k) => {
                    scene.radii[i] - scene.walls[k as usize].signed_distance(&scene.centers[i])
                }
            }
        };
        // Contact forces at the raised overlaps.
        let forces: Vec<Real> = list
            .contacts()
            .iter()
            .enumerate()
            .map(|(c, ct)| law.normal_force(&ct.pair, h_geom(ct) + u[n3 + c]).force)
            .collect();
        let closed = forces.iter().filter(|p| **p > 0.0).count();
        assert!(closed >= 4, "{closed} closed contacts");
        // The exact right-hand side, from the residual without weights (nothing skipped).
        let mut exact = vec![0.0; u.len()];
        layout.residual(scene, &law, &law, &list, kappa, &u, &mut exact, None);
        assert_eq!(
            r[..n3],
            exact[..n3],
            "{form:?}: the force rows do not depend on weights"
        );
        let mut gammas = vec![0.0; list.len()];
        w.apply(&forces, &mut gammas);
        for (c, g) in gammas.iter().enumerate() {
            let rhs = u[n3 + c] - exact[n3 + c] / kappa;
            if r[n3 + c] != exact[n3 + c] {
                // Skipped: read with a zero right-hand side and weighted to zero; the exact
                // right-hand side leaves the candidate open too.
                skipped += 1;
                assert_eq!(r[n3 + c], kappa * u[n3 + c], "{form:?} contact {c}");
                assert_eq!(*g, 0.0, "{form:?} contact {c}");
                assert_eq!(forces[c], 0.0, "{form:?} contact {c}");
                let h = h_geom(&list.contacts()[c]);
                assert!(h + rhs < 0.0 && h < 0.0, "{form:?} contact {c}");
                continue;
            }
            assert!(
                (g - rhs).abs() <= 1e-12 * rhs.abs().max(1e-6 * R),
                "{form:?} contact {c}: {g} vs {rhs}"
            );
        }
    }
    skipped
}

/// The gamma weights relaxation updates the gammas with reproduce the right-hand side of
/// (2b) at the state they are taken at, in both forms.
#[test]
fn gamma_weights_reproduce_the_right_hand_side_of_2b() {
    let sys = cluster(Box::new(Nonlocal::new(NonlocalForm::Paper, 1.0)), 3.5 * R);
    weights_against_the_exact_right_hand_side(&sys.scene);
}

/// Two lightly loaded pairs on a floor, 0.3 R apart: relaxation's check skips the
/// candidates between the pairs, which no gamma of such loads can close, and only those.
#[test]
fn relaxation_checks_skip_candidates_no_gamma_can_close() {
    let z = R - 1e-4 * R;
    let scene = Scene {
        centers: vec![
            Vec3::new(0.0, 0.0, z),
            Vec3::new(2.0 * R - 1e-4 * R, 0.0, z),
            Vec3::new(0.0, 2.3 * R, z),
            Vec3::new(2.0 * R - 1e-4 * R, 2.3 * R, z),
        ],
        radii: vec![R; 4],
        materials: vec![mat(0.35), mat(0.45), mat(0.35), mat(0.4)],
        walls: vec![Wall::plane("bottom", Vec3::zeros(), Vec3::z())],
    };
    // Per form, the two candidates across the gap (0.3 R; the diagonals are 1.05 R apart,
    // beyond the margin).
    assert_eq!(weights_against_the_exact_right_hand_side(&scene), 4);
}

/// A restored state gives each candidate its own gamma whatever the order of the saved
/// entries (a rebuild's are in the candidates' order and merge; others go through a map),
/// and zero to a candidate the state does not name.
#[test]
fn restored_gammas_follow_their_contacts_in_any_order() {
    let mut solved = boxed(Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 1.0)));
    let rep = solved.solve(&Newton::default(), &mut LinearSolvers::default());
    assert!(rep.outcome.converged(), "{:?}", rep.outcome);
    let state = solved.save_state();
    let nonzero = state.gammas.iter().filter(|g| g.2 != 0.0).count();
    assert!(nonzero >= 8, "{nonzero} nonzero gammas");
    let restored = |gammas: Vec<(u32, Other, Real)>| {
        let mut s = boxed(Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 1.0)));
        s.restore_state(&grainpress_model::State {
            gammas,
            ..state.clone()
        });
        s.save_state().gammas
    };
    assert_eq!(restored(state.gammas.clone()), state.gammas);
    let mut reversed = state.gammas.clone();
    reversed.reverse();
    assert_eq!(restored(reversed), state.gammas);
    // Every other entry dropped, in order and reversed: those candidates start from zero.
    let mut want = state.gammas.clone();
    want.iter_mut().step_by(2).for_each(|g| g.2 = 0.0);
    let kept: Vec<_> = state.gammas.iter().skip(1).step_by(2).copied().collect();
    assert_eq!(restored(kept.clone()), want);
    assert_eq!(restored(kept.into_iter().rev().collect()), want);
}

/// Relaxation's check (`System::check`: the residual with the gamma weights, what a
/// benchmark times) measures what Newton's residual measures, under either law, and takes
/// the weights only for a per-particle law.
#[test]
fn a_check_measures_what_the_residual_measures() {
    for law in [
        Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 1.0)) as Box<dyn ContactLaw>,
        Box::new(Nonlocal::new(NonlocalForm::Paper, 1.0)),
        Box::new(Hertz),
    ] {
        let per_particle = law.nonlocal().is_some();
        let sys = cluster(law, 3.5 * R);
        let u = sys.unknowns();
        let mut r = vec![0.0; u.len()];
        let residual = sys.problem().evaluate(&u, &mut r, None).error;
        let mut weights = grainpress_model::nonlocal::GammaWeights::default();
        let check = sys.check(&mut weights);
        assert!(residual > 1.0, "the cluster is not in balance: {residual}");
        assert_eq!(check.to_bits(), residual.to_bits());
        assert_eq!(weights.is_empty(), !per_particle);
    }
}
