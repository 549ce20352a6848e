//! The self term s(a/R, nu) against the reference table, its exact cap integral, the Legendre
//! mode sum of physics.md 4.3, its own finite differences and its small-a behaviour.

use grainpress_core::Real;
use grainpress_law_nonlocal::modes::{gauss_legendre, legendre, uhat};
use grainpress_law_nonlocal::self_term::{A_OVER_R_MAX, A_OVER_R_MIN, SelfTerm};
use std::f64::consts::PI;

const TABLE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../validation/data/nonlocal_self_table.csv"
);

/// Rows (a/R, nu, s, err) of the reference table.
fn reference_rows() -> Vec<(Real, Real, Real, Real)> {
    let mut reader = csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .from_path(TABLE)
        .expect("validation/data/nonlocal_self_table.csv is readable");
    assert_eq!(
        reader.headers().unwrap(),
        vec!["a_over_R", "nu", "s", "err"]
    );
    reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            let f = |i: usize| r[i].trim().parse::<Real>().unwrap();
            (f(0), f(1), f(2), f(3))
        })
        .collect()
}

fn grid() -> Vec<Real> {
    // log-spaced over [0.01, 0.6] plus the table's own points
    let mut a: Vec<Real> = (0..=120)
        .map(|i| {
            (A_OVER_R_MIN.ln() + (A_OVER_R_MAX / A_OVER_R_MIN).ln() * Real::from(i) / 120.0).exp()
        })
        .collect();
    a.extend([0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6]);
    a.retain(|&a| (A_OVER_R_MIN..=A_OVER_R_MAX).contains(&a));
    a
}

#[test]
fn matches_every_row_of_the_reference_table() {
    let rows = reference_rows();
    assert_eq!(rows.len(), 81);
    let mut terms: Vec<SelfTerm> = Vec::new();
    let mut max_err: Real = 0.0;
    let mut worst = (0.0, 0.0);
    for (a, nu, s_ref, _err) in rows {
        let term = match terms.iter().position(|t| t.nu() == nu) {
            Some(i) => &terms[i],
            None => {
                terms.push(SelfTerm::new(nu));
                terms.last().unwrap()
            }
        };
        let v = term.eval(a);
        assert!(!v.clamped);
        let err = (v.s - s_ref).abs();
        assert!(
            err < 2e-3,
            "a/R {a} nu {nu}: s = {} vs reference {s_ref}",
            v.s
        );
        if err > max_err {
            max_err = err;
            worst = (a, nu);
        }
    }
    eprintln!("self table: max |s - s_ref| = {max_err:.2e} at a/R, nu = {worst:?}");
}

#[test]
fn table_matches_the_exact_cap_integral() {
    for nu in [-0.5, 0.0, 0.35, 0.45, 0.5] {
        let term = SelfTerm::new(nu);
        let (mut es, mut eds) = (0.0 as Real, 0.0 as Real);
        for a in grid() {
            let v = term.eval(a);
            es = es.max((v.s - term.eval_exact(a)).abs());
            // derivative against central differences of the exact integral
            let h = 1e-4 * a;
            let fd = (term.eval_exact(a + h) - term.eval_exact(a - h)) / (2.0 * h);
            eds = eds.max((v.ds_da - fd).abs() / fd.abs().max(0.01));
        }
        eprintln!("nu {nu}: self table vs exact {es:.1e}, ds/da rel {eds:.1e}");
        assert!(es < 1e-8, "nu {nu}: {es:e}");
        assert!(eds < 1e-6, "nu {nu}: {eds:e}");
    }
}

#[test]
fn derivative_matches_central_differences_of_the_table() {
    let term = SelfTerm::new(0.35);
    for a in grid().into_iter().filter(|&a| a > 0.0101 && a < 0.599) {
        // Not too small a step: the panels join with value jumps of ~1e-11.
        let h = 1e-3 * a;
        let fd = (term.eval(a + h).s - term.eval(a - h).s) / (2.0 * h);
        let d = term.eval(a).ds_da;
        assert!(
            (d - fd).abs() < 1e-6 * fd.abs().max(0.01),
            "a {a}: {d} vs {fd}"
        );
    }
}

/// physics.md 4.3's own recipe: Legendre coefficients of the cap by Gauss quadrature and the
/// mode sum sum_{n != 1} Uhat_n p_n, truncated at N = 640 R/a. Converges to the exact cap
/// integral like 1/N.
#[test]
fn agrees_with_the_truncated_mode_sum() {
    let nu = 0.35;
    let alpha: Real = 0.5;
    let n_max = (640.0 / alpha) as usize;
    let (gx, gw) = gauss_legendre(2 * n_max);
    let mut p = vec![0.0; n_max + 1];
    for (x, w) in gx.iter().zip(&gw) {
        // sin t = alpha sin phi, p = p0 cos phi, p0 = 1
        let phi = 0.25 * PI * (1.0 + x);
        let (sp, cp) = phi.sin_cos();
        let cos_t = (1.0 - alpha * alpha * sp * sp).sqrt();
        let weight = 0.25 * PI * w * cp * alpha * alpha * sp * cp / cos_t;
        let (mut p_prev, mut p_n) = (1.0, cos_t);
        p[0] += weight;
        p[1] += weight * cos_t;
        for n in 1..n_max {
            let nf = n as Real;
            let next = ((2.0 * nf + 1.0) * cos_t * p_n - nf * p_prev) / (nf + 1.0);
            p_prev = p_n;
            p_n = next;
            p[n + 1] += weight * p_n;
        }
    }
    let u_centre: Real = (0..=n_max)
        .filter(|&n| n != 1)
        .map(|n| uhat(n as u32, nu) * (2.0 * n as Real + 1.0) / 2.0 * p[n] * legendre(n, 1.0))
        .sum();
    let s_modes =
        (u_centre + PI * alpha * (1.0 - nu * nu) / 2.0) / (2.0 / 3.0 * PI * alpha * alpha);
    let s = SelfTerm::new(nu).eval(alpha).s;
    eprintln!("a/R 0.5: mode sum ({n_max} modes) {s_modes:.8}, table {s:.8}");
    assert!((s_modes - s).abs() < 1e-5, "{s_modes} vs {s}");
}

/// s varies like ln(a/R) at small a, with the slope -C1/(4 pi) = (1+nu)(1-2nu)^2/(2 pi) set by
/// the 1/n term of the modes, and not at all for nu = 0.5.
#[test]
fn logarithmic_at_small_contact_radius() {
    let slope = |term: &SelfTerm, a: Real| a * term.eval(a).ds_da;
    let term = SelfTerm::new(0.35);
    let expected = (1.0 + 0.35) * (1.0f64 - 0.7).powi(2) / (2.0 * PI);
    let at_min = slope(&term, A_OVER_R_MIN);
    eprintln!("nu 0.35: a ds/da at a/R = 0.01 is {at_min:.6}, ln-slope {expected:.6}");
    assert!((at_min - expected).abs() < 0.02 * expected);
    // s(0.01) - s(0.02) ~ slope * ln(1/2)
    let drop = term.eval(0.01).s - term.eval(0.02).s;
    assert!((drop - expected * (0.5f64).ln()).abs() < 0.03 * expected);
    let incompressible = SelfTerm::new(0.5);
    assert!(slope(&incompressible, A_OVER_R_MIN).abs() < 0.1 * expected);
}

#[test]
fn moderate_contact_radius_values() {
    for nu in [0.35, 0.4, 0.45] {
        let term = SelfTerm::new(nu);
        for a in [0.05, 0.1, 0.2, 0.3] {
            let s = term.eval(a).s;
            assert!((0.345..=0.42).contains(&s), "nu {nu} a/R {a}: s = {s}");
        }
    }
}

#[test]
fn clamped_outside_the_table() {
    let term = SelfTerm::new(0.45);
    let lo = term.eval(A_OVER_R_MIN);
    let hi = term.eval(A_OVER_R_MAX);
    assert!(!lo.clamped && !hi.clamped);
    for a in [0.0, 1e-6, 0.00999] {
        let v = term.eval(a);
        assert!(v.clamped && v.ds_da == 0.0 && (v.s - lo.s).abs() < 1e-12);
    }
    for a in [0.6001, 0.9, 5.0] {
        let v = term.eval(a);
        assert!(v.clamped && v.ds_da == 0.0 && (v.s - hi.s).abs() < 1e-12);
    }
    assert!(term.eval(Real::NAN).s.is_nan());
}
