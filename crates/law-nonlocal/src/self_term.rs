//! The self term s(a/R, nu) of physics.md 4.3: how a free sphere's own response to one Hertzian
//! contact, measured from its centre, differs from the half-space Hertz response, in units of
//! P/(E R).
//!
//! The cap `p = p0 sqrt(1 - sin^2 t / (a/R)^2)` (axial resultant `P = (2/3) pi p0 a^2`) pushes
//! the centre of the cap outwards by `(R/E) sum_{n != 1} Uhat_n p_n`, which is the cap integral
//! of the point-force kernel: `u_c = (R/E) 2 pi int p(t) k(t) sin t dt`. Instead of ~40 R/a
//! Legendre modes with their truncation error, the integral is taken directly over the kernel's
//! exact representation (closed forms plus the remainder integral of [`crate::kernel`]), with
//! the substitution `sin t = (a/R) sin phi`, which removes the square-root edge of the cap and
//! the 1/s singularity of the kernel; the `ln(sin phi)` of the kernel's logarithm is integrated
//! in closed form. Then `s = (u_c + pi p0 a (1 - nu^2)/(2E)) E R / P`.
//!
//! [`SelfTerm::new`] tabulates s in a/R itself on panels graded by binade, as the cross
//! kernel's table is (8 panels per binade from 2^-7, degree 8 Chebyshev interpolants stored as
//! local monomials; [`crate::kernel`]); [`SelfTerm::eval`] reads the panel off the bits of a/R
//! and costs two interleaved Horner chains, without a logarithm or a division.

use crate::kernel::{GradedPoly, Remainder, smooth_part};
use crate::modes::{ModeFractions, gauss_legendre};
use grainpress_core::Real;
use std::f64::consts::{FRAC_PI_4, LN_2, PI};

/// Smallest tabulated contact radius a/R; below it [`SelfTerm::eval`] clamps.
pub const A_OVER_R_MIN: Real = 0.01;
/// Largest tabulated contact radius a/R; above it [`SelfTerm::eval`] clamps.
pub const A_OVER_R_MAX: Real = 0.6;

/// Gauss points in phi over the cap.
const CAP_POINTS: usize = 24;
/// Coefficients per panel (degree + 1).
const TABLE_COEFFS: usize = 9;

/// Value of the self term at one contact radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SelfValue {
    /// s(a/R, nu), dimensionless: the self part of the nonlocal term is `P s/(E R)`.
    pub s: Real,
    /// ds/d(a/R). Zero where `clamped`.
    pub ds_da: Real,
    /// True if a/R was outside [[`A_OVER_R_MIN`], [`A_OVER_R_MAX`]] and the value is that at
    /// the nearer bound.
    pub clamped: bool,
}

/// The self term s(a/R, nu) of one material, tabulated once (physics.md 4.3).
#[derive(Clone, Debug)]
pub struct SelfTerm {
    nu: Real,
    /// s against a/R.
    table: GradedPoly<TABLE_COEFFS>,
    at_min: SelfValue,
    at_max: SelfValue,
    cap: CapIntegral,
}

impl SelfTerm {
    /// Builds the table for Poisson ratio `nu`.
    ///
    /// # Panics
    /// If `nu` is outside (-1, 0.5].
    pub fn new(nu: Real) -> Self {
        let cap = CapIntegral::new(nu);
        // The panels above the one that holds A_OVER_R_MAX are never read: built on the
        // value at that panel's top.
        let top = GradedPoly::<TABLE_COEFFS>::panel_end(A_OVER_R_MAX);
        let at_top = cap.self_term(top);
        let table = GradedPoly::interpolate(A_OVER_R_MIN, |a| {
            if a < top { cap.self_term(a) } else { at_top }
        });
        let clamp = |a: Real| SelfValue {
            s: table.value(a),
            ds_da: 0.0,
            clamped: true,
        };
        let at_min = clamp(A_OVER_R_MIN);
        let at_max = clamp(A_OVER_R_MAX);
        Self {
            nu,
            table,
            at_min,
            at_max,
            cap,
        }
    }

    /// The Poisson ratio the table was built for.
    pub fn nu(&self) -> Real {
        self.nu
    }

    /// s and ds/d(a/R) at the contact radius `a_over_r` = a/R (R the radius of this particle).
    /// Outside [[`A_OVER_R_MIN`], [`A_OVER_R_MAX`]] the value at the nearer bound with
    /// `ds_da = 0`, `clamped = true`. NaN gives NaN. Accuracy: 3e-14 against the direct cap
    /// integral ([`SelfTerm::eval_exact`], itself converged to ~1e-10).
    #[inline]
    pub fn eval(&self, a_over_r: Real) -> SelfValue {
        if a_over_r < A_OVER_R_MIN {
            return self.at_min;
        }
        if a_over_r > A_OVER_R_MAX {
            return self.at_max;
        }
        let (s, ds_da) = self.table.eval(a_over_r);
        SelfValue {
            s,
            ds_da,
            clamped: false,
        }
    }

    /// Reference evaluation by the direct cap integral, no table, no clamp; valid for
    /// 0 < a/R < 1. Costs about 0.1 ms; meant for tests and diagnostics.
    ///
    /// # Panics
    /// Unless 0 < `a_over_r` < 1.
    pub fn eval_exact(&self, a_over_r: Real) -> Real {
        assert!(
            a_over_r > 0.0 && a_over_r < 1.0,
            "a/R = {a_over_r} is outside (0, 1)"
        );
        self.cap.self_term(a_over_r)
    }
}

/// The exact cap integral: Gauss nodes in phi and the kernel's exact pieces.
#[derive(Clone, Debug)]
struct CapIntegral {
    nu: Real,
    fractions: ModeFractions,
    remainder: Remainder,
    /// (phi, weight) on [0, pi/2].
    phi: Vec<(Real, Real)>,
}

impl CapIntegral {
    fn new(nu: Real) -> Self {
        let fractions = ModeFractions::new(nu);
        let remainder = Remainder::new(&fractions);
        let (x, w) = gauss_legendre(CAP_POINTS);
        let phi = x
            .iter()
            .zip(&w)
            .map(|(x, w)| (FRAC_PI_4 * (1.0 + x), FRAC_PI_4 * w))
            .collect();
        Self {
            nu,
            fractions,
            remainder,
            phi,
        }
    }

    /// s(alpha) with alpha = a/R, p0 = E = R = 1.
    fn self_term(&self, alpha: Real) -> Real {
        let c0 = self.fractions.c0;
        let c1 = self.fractions.c1();
        let a2 = alpha * alpha;
        // int_0^{pi/2} cos^2 phi sin phi ln(sin phi) dphi
        const LOG_MOMENT: Real = LN_2 / 3.0 - 4.0 / 9.0;
        let mut sum = 0.0;
        for &(phi, w) in &self.phi {
            let (sp, cp) = phi.sin_cos();
            let sin_t = alpha * sp;
            let cos_t = (1.0 - sin_t * sin_t).sqrt();
            let cos_half = (0.5 * (1.0 + cos_t)).sqrt();
            let s = sin_t / (2.0 * cos_half);
            // p sin t dt / dphi = cos phi * alpha^2 sin phi cos phi / cos t
            let g = a2 / cos_t;
            let c2s = cp * cp * sp;
            // 4 pi k = C0/(2s) - C1 ln s + T(s), ln s = ln alpha + ln sin phi - ln(2 cos(t/2))
            let point = c0 * cos_half / alpha * cp * cp * g;
            let log_regular = -c1 * (alpha.ln() - (2.0 * cos_half).ln()) * c2s * g;
            let log_singular = -c1 * c2s * sp.ln() * (g - a2);
            let (t, _) = smooth_part(&self.fractions, self.nu, s, self.remainder.eval(s));
            sum += w * (point + log_regular + log_singular + t * c2s * g);
        }
        sum += -c1 * a2 * LOG_MOMENT;
        // u_c = 2 pi int p k sin t dt = (1/2) int p (4 pi k) sin t dt
        let u_centre = 0.5 * sum;
        let half_space = PI * alpha * (1.0 - self.nu * self.nu) / 2.0;
        let force = 2.0 / 3.0 * PI * a2;
        (u_centre + half_space) / force
    }
}
