//! The cross kernel k(theta, nu) against the reference table, the exact Legendre series, its own
//! finite differences and the exact checks of physics.md 4.2.

use grainpress_core::Real;
use grainpress_law_nonlocal::kernel::{CrossKernel, THETA_MIN_DEG};
use grainpress_law_nonlocal::modes::{ModeFractions, gauss_legendre, kernel_mode, legendre_series};
use std::f64::consts::PI;

const TABLE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../validation/data/nonlocal_kernel_table.csv"
);

/// Rows (theta in degrees, nu, k) of the reference table.
fn reference_rows() -> Vec<(Real, Real, Real)> {
    let mut reader = csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .from_path(TABLE)
        .expect("validation/data/nonlocal_kernel_table.csv is readable");
    assert_eq!(reader.headers().unwrap(), vec!["theta_deg", "nu", "k"]);
    reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            let f = |i: usize| r[i].trim().parse::<Real>().unwrap();
            (f(0), f(1), f(2))
        })
        .collect()
}

/// k and dk/dcos by direct summation of the Legendre series (modes 0, 2..=n_max) after
/// subtracting C0, C1/n and C2/(n(n+1)), whose sums are elementary:
/// sum_{n>=2} P_n = 1/(2s) - 1 - x, sum_{n>=2} P_n/n = -ln(s(1+s)) - x,
/// sum_{n>=2} P_n/(n(n+1)) = 1 - 2 ln(1+s) - x/2. Terms of k then decay like n^-3.5.
///
/// The subtracted coefficients `kernel_mode(n) - C0 - C1/n - C2/(n(n+1)) ~ n^-3` are formed
/// from the partial fractions (checked against `kernel_mode` in the unit tests) with the
/// cancellation done by hand: subtracting numerically would leave a roundoff of 1e-16 per
/// coefficient, which P_n'(-1) = n(n+1)/2 amplifies to 1e-6 in the derivative.
fn series(nu: Real, x: Real, n_max: u32) -> (Real, Real) {
    let fr = ModeFractions::new(nu);
    let (c0, c1, c2) = (fr.c0, fr.c1(), fr.c2());
    let e = fr.d - fr.b * (2.0 * nu + 1.0);
    let mut coeffs = vec![0.0; n_max as usize + 1];
    for n in 2..=n_max {
        let nf = Real::from(n);
        let q = nf * nf + (2.0 * nu + 1.0) * nf + nu + 1.0;
        coeffs[n as usize] = 2.0 * fr.a / ((nf - 1.0) * nf * (nf + 1.0))
            + (e * (-2.0 * nu * nf - (nu + 1.0)) - fr.b * (nu + 1.0) * (nf + 1.0))
                / (nf * (nf + 1.0) * q);
        if n < 200 {
            let direct = kernel_mode(n, nu) - c0 - c1 / nf - c2 / (nf * (nf + 1.0));
            assert!((coeffs[n as usize] - direct).abs() < 1e-12, "n {n}");
        }
    }
    // Halving the last term averages the partial sums n_max - 1 and n_max: at x = -1 the
    // derivative series alternates with terms ~ 1/n, and the average converges like 1/n^2.
    coeffs[n_max as usize] *= 0.5;
    let (rest, drest) = legendre_series(&coeffs, x);
    let s = (0.5 * (1.0 - x)).sqrt();
    let k = kernel_mode(0, nu)
        + c0 * (0.5 / s - 1.0 - x)
        + c1 * (-(s * (1.0 + s)).ln() - x)
        + c2 * (1.0 - 2.0 * s.ln_1p() - 0.5 * x)
        + rest;
    let dk = c0 * (0.125 / (s * s * s) - 1.0)
        + c1 * ((1.0 / s + 1.0 / (1.0 + s)) / (4.0 * s) - 1.0)
        + c2 * (0.5 / (s * (1.0 + s)) - 0.5)
        + drest;
    (k / (4.0 * PI), dk / (4.0 * PI))
}

/// Angles (degrees) covering the tabulated range, denser near the clamp.
fn angles() -> Vec<Real> {
    let mut a: Vec<Real> = (0..=200)
        .map(|i| 3.0 + 177.0 * (Real::from(i) / 200.0).powi(2))
        .collect();
    a.extend([3.0001, 3.5, 7.77, 59.99, 60.0, 90.0, 179.99, 180.0]);
    a
}

#[test]
fn matches_every_row_of_the_reference_table() {
    let mut max_err: Real = 0.0;
    let mut max_err_exact: Real = 0.0;
    let mut kernels: Vec<CrossKernel> = Vec::new();
    let rows = reference_rows();
    assert_eq!(rows.len(), 117);
    for (theta, nu, k_ref) in rows {
        let kernel = match kernels.iter().position(|k| k.nu() == nu) {
            Some(i) => &kernels[i],
            None => {
                kernels.push(CrossKernel::new(nu));
                kernels.last().unwrap()
            }
        };
        let x = theta.to_radians().cos();
        let v = kernel.eval(x);
        assert!(!v.clamped);
        let err = (v.k - k_ref).abs();
        assert!(
            err < 1e-7,
            "theta {theta} nu {nu}: k = {} vs reference {k_ref}",
            v.k
        );
        max_err = max_err.max(err);
        max_err_exact = max_err_exact.max((kernel.eval_exact(x).k - k_ref).abs());
    }
    eprintln!("kernel table: max |k - k_ref| = {max_err:.2e} (exact path {max_err_exact:.2e})");
    // The reference itself is good to 1e-9.
    assert!(max_err < 2e-9 && max_err_exact < 2e-9);
}

#[test]
fn table_matches_the_exact_representation_and_the_series() {
    for nu in [-0.9, -0.3, 0.0, 0.2, 0.35, 0.45, 0.5] {
        let kernel = CrossKernel::new(nu);
        let (mut ek, mut edk, mut sk, mut sdk) =
            (0.0 as Real, 0.0 as Real, 0.0 as Real, 0.0 as Real);
        for (i, theta) in angles().into_iter().enumerate() {
            let x = theta.to_radians().cos();
            let v = kernel.eval(x);
            let e = kernel.eval_exact(x);
            let scale = v.dk_dcos.abs().max(0.1);
            ek = ek.max((v.k - e.k).abs());
            edk = edk.max((v.dk_dcos - e.dk_dcos).abs() / scale);
            if i % 10 == 0 {
                let (k, dk) = series(nu, x, 20_000);
                sk = sk.max((e.k - k).abs());
                sdk = sdk.max((v.dk_dcos - dk).abs() / scale);
            }
        }
        eprintln!(
            "nu {nu}: table-exact {ek:.1e} (dk rel {edk:.1e}); exact-series {sk:.1e}, table dk vs series rel {sdk:.1e}"
        );
        assert!(ek < 1e-10, "nu {nu}: table vs exact {ek:e}");
        assert!(edk < 1e-8, "nu {nu}: dk table vs exact {edk:e}");
        assert!(sk < 1e-10, "nu {nu}: exact representation vs series {sk:e}");
        assert!(sdk < 1e-7, "nu {nu}: dk table vs series {sdk:e}");
    }
}

#[test]
fn derivative_matches_central_differences_of_k() {
    for nu in [0.0, 0.35, 0.45, 0.5] {
        let kernel = CrossKernel::new(nu);
        let mut worst: Real = 0.0;
        for theta in angles().into_iter().filter(|&t| t > 3.01 && t < 179.0) {
            let x = theta.to_radians().cos();
            let h = (1e-4 * (1.0 - x))
                .min(0.5 * (1.0 + x))
                .min(0.5 * (kernel.cos_theta_max() - x));
            let fd = (kernel.eval(x + h).k - kernel.eval(x - h).k) / (2.0 * h);
            let d = kernel.eval(x).dk_dcos;
            worst = worst.max((d - fd).abs() / fd.abs().max(0.1));
        }
        eprintln!("nu {nu}: dk/dcos vs central differences, max rel {worst:.1e}");
        assert!(worst < 1e-6, "nu {nu}: {worst:e}");
    }
}

/// (1/2) int_0^pi k sin t dt = -(1 - 2 nu)/(4 pi): only the n = 0 mode survives.
/// In s = sin(t/2): 2 int_0^1 k(s) s ds; the table above the clamp angle, the exact path below.
#[test]
fn mean_displacement_is_the_uniform_mode() {
    let (gx, gw) = gauss_legendre(16);
    let s_min = (0.5 * THETA_MIN_DEG.to_radians()).sin();
    for nu in [0.0, 0.2, 0.35, 0.45, 0.5] {
        let kernel = CrossKernel::new(nu);
        let k_of_s = |s: Real, exact: bool| {
            let x = 1.0 - 2.0 * s * s;
            if exact {
                kernel.eval_exact(x).k
            } else {
                kernel.eval(x).k
            }
        };
        let panel = |lo: Real, hi: Real, exact: bool| -> Real {
            gx.iter()
                .zip(&gw)
                .map(|(x, w)| {
                    let s = 0.5 * (lo + hi) + 0.5 * (hi - lo) * x;
                    0.5 * (hi - lo) * w * 2.0 * k_of_s(s, exact) * s
                })
                .sum()
        };
        let mut integral = 0.0;
        // Geometric panels towards s = 0 (the s ln s there), uniform above the clamp. On the
        // last sliver [0, hi] (hi ~ 1.6e-6, where cos theta can no longer resolve s) only the
        // leading term of 2 k s, C0/(4 pi), counts: the rest is O(hi^2) ~ 2e-12.
        let mut hi = s_min;
        for _ in 0..14 {
            integral += panel(0.5 * hi, hi, true);
            hi *= 0.5;
        }
        integral += ModeFractions::new(nu).c0 / (4.0 * PI) * hi;
        let n = 32;
        for i in 0..n {
            let lo = s_min + (1.0 - s_min) * Real::from(i) / Real::from(n);
            let hi = s_min + (1.0 - s_min) * Real::from(i + 1) / Real::from(n);
            integral += panel(lo, hi, false);
        }
        let exact = -(1.0 - 2.0 * nu) / (4.0 * PI);
        eprintln!(
            "nu {nu}: (1/2) int k sin = {integral:.12}, exact {exact:.12}, diff {:.1e}",
            integral - exact
        );
        assert!(
            (integral - exact).abs() < 1e-10,
            "nu {nu}: {integral} vs {exact}"
        );
    }
}

#[test]
fn small_angles_are_clamped_and_roundoff_is_tolerated() {
    let kernel = CrossKernel::new(0.35);
    let at_min = kernel.eval(kernel.cos_theta_max());
    assert!(!at_min.clamped);
    eprintln!(
        "nu 0.35: k at the {THETA_MIN_DEG} degree clamp = {:.4}",
        at_min.k
    );
    for x in [
        kernel.cos_theta_max() + 1e-12,
        0.9999,
        1.0,
        1.0 + 1e-14,
        2.0,
    ] {
        let v = kernel.eval(x);
        assert!(v.clamped, "cos {x}");
        assert_eq!(v.dk_dcos, 0.0);
        assert!((v.k - at_min.k).abs() < 1e-12, "continuous at the clamp");
    }
    // k -> -infinity as theta -> 0: the clamped value is strongly negative and the exact
    // path keeps decreasing below the clamp.
    assert!(at_min.k < -3.0);
    assert!(kernel.eval_exact(1.0_f64.to_radians().cos()).k < at_min.k - 5.0);
    // cos theta below -1 by roundoff is read as -1, unflagged.
    let antipode = kernel.eval(-1.0);
    let below = kernel.eval(-1.0 - 1e-15);
    assert!(!below.clamped);
    assert_eq!(below, antipode);
    assert!(antipode.dk_dcos.is_finite());
    assert!(kernel.eval(Real::NAN).k.is_nan());
}

/// Sign pattern of physics.md 4.2: bulging (k > 0) between about 35 and 110 degrees, k < 0 near
/// the force and on the far side.
#[test]
fn bulging_band() {
    for nu in [0.35, 0.45] {
        let kernel = CrossKernel::new(nu);
        let k = |deg: Real| kernel.eval(deg.to_radians().cos()).k;
        assert!(
            k(20.0) < 0.0 && k(50.0) > 0.0 && k(90.0) > 0.0 && k(130.0) < 0.0 && k(180.0) < 0.0
        );
    }
}

/// k does not depend on E or R, by construction: the kernel is built from nu alone, so two
/// materials with the same nu and different E share one table, and the displacement scales as
/// P/(E R) outside it. Here: the dimensional displacement from the mode series of physics.md
/// 4.1, `u = (R/E) sum Uhat_n p_n P_n`, with the point-force coefficients
/// `p_n = (2n+1) P/(4 pi R^2)`, times E R/P, is the same k for any E and R.
#[test]
fn independent_of_young_modulus_and_radius() {
    let nu = 0.35;
    let kernel = CrossKernel::new(nu);
    let x = 75.0_f64.to_radians().cos();
    let force = 3.0;
    for (e, r) in [(1.0, 1.0), (7.0e9, 1.25e-4), (2.0e5, 30.0)] {
        let fr = ModeFractions::new(nu);
        // Same accelerated series as above, in dimensional form.
        let n_max = 20_000u32;
        let mut coeffs = vec![0.0; n_max as usize + 1];
        for n in 2..=n_max {
            let nf = Real::from(n);
            let p_n = (2.0 * nf + 1.0) * force / (4.0 * PI * r * r);
            let uhat_n = kernel_mode(n, nu) / (2.0 * nf + 1.0);
            let asym = (fr.c0 + fr.c1() / nf + fr.c2() / (nf * (nf + 1.0))) / (2.0 * nf + 1.0);
            coeffs[n as usize] = (r / e) * (uhat_n - asym) * p_n;
        }
        let s = (0.5 * (1.0 - x)).sqrt();
        let closed = fr.c0 * (0.5 / s - 1.0 - x)
            + fr.c1() * (-(s * (1.0 + s)).ln() - x)
            + fr.c2() * (1.0 - 2.0 * s.ln_1p() - 0.5 * x);
        let u = (r / e) * kernel_mode(0, nu) * force / (4.0 * PI * r * r)
            + (r / e) * closed * force / (4.0 * PI * r * r)
            + legendre_series(&coeffs, x).0;
        let k = u * e * r / force;
        assert!((k - kernel.eval(x).k).abs() < 1e-10, "E {e} R {r}: {k}");
    }
}

/// The value-only evaluation gives the full evaluation's k and clamp flag, bit for bit, over
/// every angle, below the clamp and past the ends of [-1, 1].
#[test]
fn value_alone_is_the_full_evaluations_value_bit_for_bit() {
    for nu in [0.0, 0.35, 0.45, 0.5] {
        let kernel = CrossKernel::new(nu);
        let n = 20_001;
        for i in 0..=n {
            let c = -1.0001 + 2.0002 * i as Real / n as Real;
            let full = kernel.eval(c);
            let (k, clamped) = kernel.value(c);
            assert_eq!(k.to_bits(), full.k.to_bits(), "nu {nu}, cos {c}");
            assert_eq!(clamped, full.clamped, "nu {nu}, cos {c}");
        }
    }
}
