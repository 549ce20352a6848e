//! One sphere between two rigid plates (physics.md 4.4 and 5.2): the nonlocal term of each
//! contact is gamma = P (k(pi, nu) + s(a/R, nu))/(E R) and makes the sphere stiffer than Hertz.
//!
//! Units E = R = 1. Each plate moves towards the centre by d; sphere-plane Hertz coefficient
//! nH = (4/3) E/(1 - nu^2) sqrt(R); h = d + gamma (gamma adds to the approach, positive gamma
//! raises h); a = sqrt(R h).

use grainpress_core::Real;
use grainpress_law_nonlocal::kernel::CrossKernel;
use grainpress_law_nonlocal::self_term::SelfTerm;

struct Plates {
    force: Real,
    hertz: Real,
    gamma_over_force: Real,
}

/// Solves P = nH (d + P (k(pi) + s(a))/(E R))^(3/2) by fixed-point iteration.
fn squeeze(nu: Real, d: Real) -> Plates {
    let kernel = CrossKernel::new(nu);
    let self_term = SelfTerm::new(nu);
    let n_hertz = 4.0 / 3.0 / (1.0 - nu * nu);
    let k_pi = kernel.eval(-1.0).k;
    let hertz = n_hertz * d.powf(1.5);
    let mut force = hertz;
    let mut coefficient = 0.0;
    for iteration in 0.. {
        assert!(iteration < 100, "fixed point did not converge");
        let gamma = force * coefficient;
        let h = d + gamma;
        let a = h.sqrt();
        let s = self_term.eval(a);
        assert!(!s.clamped);
        coefficient = k_pi + s.s;
        let next = n_hertz * (d + force * coefficient).powf(1.5);
        let done = (next - force).abs() <= 1e-15 * force;
        force = next;
        if done {
            break;
        }
    }
    Plates {
        force,
        hertz,
        gamma_over_force: coefficient,
    }
}

#[test]
fn nonlocal_sphere_between_plates_is_four_percent_stiffer_than_hertz() {
    let nu = 0.35;
    let d = 0.01;
    let p = squeeze(nu, d);
    let excess = p.force / p.hertz - 1.0;
    eprintln!(
        "nu {nu}, d/R {d}: gamma = {:.4} P/(E R), P/P_Hertz - 1 = {:.2} %",
        p.gamma_over_force,
        100.0 * excess
    );
    // physics.md 4.4: about +0.17 P/(E R)
    assert!(
        (p.gamma_over_force - 0.17).abs() < 0.01,
        "{}",
        p.gamma_over_force
    );
    // physics.md 4: about 4 % stiffer than Hertz at d/R = 0.01
    assert!((excess - 0.040).abs() < 0.005, "excess {excess}");
}

#[test]
fn stiffening_for_the_second_material_and_over_the_stroke() {
    for nu in [0.35, 0.45] {
        let mut last = 0.0;
        for d in [0.002, 0.005, 0.01, 0.02, 0.05] {
            let p = squeeze(nu, d);
            let excess = p.force / p.hertz - 1.0;
            eprintln!(
                "nu {nu}, d/R {d}: gamma = {:.4} P/(E R), P/P_Hertz - 1 = {:.2} %",
                p.gamma_over_force,
                100.0 * excess
            );
            assert!(p.gamma_over_force > 0.0, "stiffer than Hertz");
            // The stiffening grows with the load (gamma ~ P grows faster than d).
            assert!(excess > last);
            last = excess;
        }
    }
}

/// The cross part alone (k(pi) < 0) makes the sphere softer than Hertz; only with the self part
/// is it stiffer (physics.md 4: "about 5 % softer ... with the cross part alone").
#[test]
fn cross_part_alone_is_softer() {
    let nu = 0.35;
    let d: Real = 0.01;
    let k_pi = CrossKernel::new(nu).eval(-1.0).k;
    assert!(k_pi < 0.0);
    let n_hertz = 4.0 / 3.0 / (1.0 - nu * nu);
    let mut force = n_hertz * d.powf(1.5);
    for _ in 0..100 {
        force = n_hertz * (d + force * k_pi).powf(1.5);
    }
    let excess = force / (n_hertz * d.powf(1.5)) - 1.0;
    eprintln!(
        "nu {nu}, d/R {d}: cross part only, P/P_Hertz - 1 = {:.2} %",
        100.0 * excess
    );
    assert!(excess < -0.03 && excess > -0.07, "{excess}");
}
