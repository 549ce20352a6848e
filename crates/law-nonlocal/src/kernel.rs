//! The cross kernel k(theta, nu) of physics.md 4.2: outward surface displacement `P k/(E R)` at
//! polar angle theta from an inward point force P on a free sphere, modes n = 0, 2, 3, ...
//!
//! With `s = sin(theta/2)`, `x = cos(theta)` and `(2n+1) Uhat_n = C0 + C1/n + r_n`,
//!
//! `4 pi k = Uhat_0 + C0 (1/(2s) - 1 - x) + C1 (-ln(s(1+s)) - x) + R(s)`,  `R = sum_{n>=2} r_n P_n(x)`.
//!
//! The remainder R is summed exactly, once per material, through the partial fractions of
//! [`ModeFractions`]: `r_n = int_0^1 t^(n-1) rho(t) dt` with an elementary `rho`, so
//! `R(s) = int_0^1 rho(t) (G(x,t) - 1 - x t)/t dt`, `G = (1 - 2xt + t^2)^(-1/2)` the Legendre
//! generating function. `rho(1) = 0`, so the integrand is bounded; its only feature is a kink of
//! width ~2s at t = 1, which a Gauss rule graded geometrically towards t = 1 resolves to roundoff.
//! [`CrossKernel::new`] tabulates the smooth part
//! `T(s) = 4 pi k - C0/(2s) + C1 ln s` on `s in [sin(THETA_MIN/2), 1]` as piecewise Chebyshev
//! interpolants (32 panels, degree 8) stored as local monomials; [`CrossKernel::eval`] costs a
//! square root, a logarithm, a division and two interleaved Horner chains.
//! docs/laws/nonlocal-kernel.md gives the derivation, the measured accuracy and the cost.

use crate::modes::{ModeFractions, gauss_legendre};
use grainpress_core::Real;
use std::f64::consts::PI;

/// Smallest angle between two contacts of one particle at which the kernel is evaluated, in
/// degrees. k -> -infinity as theta -> 0; below this angle [`CrossKernel::eval`] returns the
/// value at `THETA_MIN_DEG` with zero derivative and `clamped = true`. Two equal spheres touching
/// one sphere are at least 60 degrees apart, a wall and an equal sphere at least 90 degrees, so
/// the clamp only acts for heavily overlapped or strongly polydisperse neighbourhoods.
pub const THETA_MIN_DEG: Real = 3.0;

/// Number of Gauss points per panel of the remainder integral.
const QUAD_POINTS: usize = 16;
/// Most geometric panels towards t = 0 (see [`Remainder::new`]).
const LOW_LEVELS_MAX: usize = 60;
/// Deepest geometric level towards t = 1 (panel width 2^-HIGH_LEVELS).
const HIGH_LEVELS: usize = 40;
/// Panels of the piecewise table of T(s).
const TABLE_PANELS: usize = 32;
/// Coefficients per panel (degree + 1).
const TABLE_COEFFS: usize = 9;

/// Value of the cross kernel at one angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KernelValue {
    /// k(theta, nu): outward displacement times E R / P, dimensionless.
    pub k: Real,
    /// dk/d(cos theta). Zero where `clamped`.
    pub dk_dcos: Real,
    /// True if theta was below [`THETA_MIN_DEG`] and the value is that at the minimum angle.
    pub clamped: bool,
}

/// Piecewise polynomial on uniform panels of [lo, hi]: on each panel the local coordinate
/// y in [-1, 1] and ascending monomial coefficients of a Chebyshev interpolant in y.
#[derive(Clone, Debug)]
pub(crate) struct PiecewisePoly<const N: usize> {
    lo: Real,
    inv_h: Real,
    coef: Vec<[Real; N]>,
}

impl<const N: usize> PiecewisePoly<N> {
    /// Interpolates `f` at the N Chebyshev points of each of `panels` panels.
    pub(crate) fn interpolate(
        lo: Real,
        hi: Real,
        panels: usize,
        mut f: impl FnMut(Real) -> Real,
    ) -> Self {
        let h = (hi - lo) / panels as Real;
        let nodes: Vec<Real> = (0..N)
            .map(|j| (PI * (j as Real + 0.5) / N as Real).cos())
            .collect();
        // Monomial coefficients of T_0 .. T_{N-1}.
        let mut cheb_mono = vec![[0.0; N]; N];
        cheb_mono[0][0] = 1.0;
        if N > 1 {
            cheb_mono[1][1] = 1.0;
        }
        for k in 2..N {
            for i in 0..N {
                let shifted = if i > 0 {
                    2.0 * cheb_mono[k - 1][i - 1]
                } else {
                    0.0
                };
                cheb_mono[k][i] = shifted - cheb_mono[k - 2][i];
            }
        }
        let coef = (0..panels)
            .map(|p| {
                let mid = lo + h * (p as Real + 0.5);
                let values: Vec<Real> = nodes.iter().map(|&y| f(mid + 0.5 * h * y)).collect();
                let mut mono = [0.0; N];
                for (k, row) in cheb_mono.iter().enumerate() {
                    let scale = if k == 0 { 1.0 } else { 2.0 } / N as Real;
                    let ck: Real = values
                        .iter()
                        .enumerate()
                        .map(|(j, v)| v * (PI * k as Real * (j as Real + 0.5) / N as Real).cos())
                        .sum::<Real>()
                        * scale;
                    for (m, r) in mono.iter_mut().zip(row) {
                        *m += ck * r;
                    }
                }
                mono
            })
            .collect();
        Self {
            lo,
            inv_h: 1.0 / h,
            coef,
        }
    }

    /// The value alone at z, the same bits as [`PiecewisePoly::eval`]'s.
    #[inline]
    pub(crate) fn value(&self, z: Real) -> Real {
        let u = (z - self.lo) * self.inv_h;
        let i = (u as usize).min(self.coef.len() - 1);
        let y = 2.0 * (u - i as Real) - 1.0;
        let c = &self.coef[i];
        let mut v = c[N - 1];
        for j in (0..N - 1).rev() {
            v = v * y + c[j];
        }
        v
    }

    /// Value and derivative at z (extrapolates from the end panels outside [lo, hi]).
    #[inline]
    pub(crate) fn eval(&self, z: Real) -> (Real, Real) {
        let u = (z - self.lo) * self.inv_h;
        // `as` saturates (NaN -> 0), so the index is always valid.
        let i = (u as usize).min(self.coef.len() - 1);
        let y = 2.0 * (u - i as Real) - 1.0;
        let c = &self.coef[i];
        let mut v = c[N - 1];
        let mut d = 0.0;
        for j in (0..N - 1).rev() {
            d = d * y + v;
            v = v * y + c[j];
        }
        (v, 2.0 * self.inv_h * d)
    }
}

/// The exact remainder `R(s) = sum_{n>=2} r_n P_n(1 - 2 s^2)` by its integral representation,
/// with fixed Gauss nodes and the weights `w_i rho(t_i)` precomputed once per material.
#[derive(Clone, Debug)]
pub(crate) struct Remainder {
    /// Panels on [0, 1/2], graded towards 0 (used for every s).
    low: Vec<(Real, Real)>,
    /// `levels[k-1]`: panel [1 - 2^-k, 1 - 2^-(k+1)], k = 1..HIGH_LEVELS.
    levels: Vec<Vec<(Real, Real)>>,
    /// `tails[k-1]`: panel [1 - 2^-k, 1].
    tails: Vec<Vec<(Real, Real)>>,
}

impl Remainder {
    pub(crate) fn new(fr: &ModeFractions) -> Self {
        let (gx, gw) = gauss_legendre(QUAD_POINTS);
        let c1 = fr.c1();
        let rho = |t: Real| {
            let l = -t.ln();
            let e = (fr.alpha * l).exp();
            // sin(beta l)/beta and cos(beta l), continued to beta^2 <= 0.
            let (sb, cb) = if fr.beta_sq > 0.0 {
                let beta = fr.beta_sq.sqrt();
                ((beta * l).sin() / beta, (beta * l).cos())
            } else if fr.beta_sq < 0.0 {
                let beta = (-fr.beta_sq).sqrt();
                ((beta * l).sinh() / beta, (beta * l).cosh())
            } else {
                (l, 1.0)
            };
            fr.a / t + fr.b * e * (fr.alpha * sb + cb) + fr.d * e * sb - c1
        };
        let panel = |lo: Real, hi: Real| -> Vec<(Real, Real)> {
            gx.iter()
                .zip(&gw)
                .map(|(&x, &w)| {
                    let t = 0.5 * (lo + hi) + 0.5 * (hi - lo) * x;
                    (t, 0.5 * (hi - lo) * w * rho(t))
                })
                .collect()
        };
        let half = |k: usize| 0.5f64.powi(k as i32);
        // Towards t = 0 the integrand is smooth except for a term ~ t^(1 + e), e = -alpha
        // (complex roots) or -alpha - sqrt(-beta_sq) (real roots, nu < -sqrt(3)/2). Panels
        // [2^-(j+1), 2^-j], j = 1..levels, then [0, 2^-(levels+1)], with levels chosen so that
        // the last panel's share, ~ 2^-((levels+1)(2+e)), is below 1e-12.
        let e = -fr.alpha - (-fr.beta_sq).max(0.0).sqrt();
        let levels = (28.0 / ((2.0 + e).max(0.5) * std::f64::consts::LN_2)).ceil() as usize;
        let levels = levels.clamp(10, LOW_LEVELS_MAX);
        let mut low = panel(0.0, half(levels + 1));
        for j in (1..=levels).rev() {
            low.extend(panel(half(j + 1), half(j)));
        }
        let levels = (1..=HIGH_LEVELS)
            .map(|k| panel(1.0 - half(k), 1.0 - half(k + 1)))
            .collect();
        let tails = (1..=HIGH_LEVELS)
            .map(|k| panel(1.0 - half(k), 1.0))
            .collect();
        Self { low, levels, tails }
    }

    /// `(R(s), dR/ds)` for s in [0, 1]; cost about (11 + log2(1/s)) * 16 square roots.
    pub(crate) fn eval(&self, s: Real) -> (Real, Real) {
        let x = 1.0 - 2.0 * s * s;
        let s2x4 = 4.0 * s * s;
        // Resolve the kink of width ~2s at t = 1 with panels no wider than 2s.
        let depth = if s > 0.0 {
            (1.0 / (2.0 * s)).log2().ceil().max(1.0) as usize
        } else {
            1
        };
        let depth = depth.clamp(1, HIGH_LEVELS);
        let mut r = 0.0;
        let mut dr = 0.0;
        let mut add = |pts: &[(Real, Real)]| {
            for &(t, w) in pts {
                let q = (1.0 - t) * (1.0 - t) + s2x4 * t;
                let sq = q.sqrt();
                // (G - 1 - x t)/t without cancellation in G - 1.
                r += w * ((2.0 * x - t) / (sq * (1.0 + sq)) - x);
                // d/dx of the same: q^(-3/2) - 1.
                dr += w * (1.0 / (q * sq) - 1.0);
            }
        };
        add(&self.low);
        for lvl in &self.levels[..depth - 1] {
            add(lvl);
        }
        add(&self.tails[depth - 1]);
        (r, -4.0 * s * dr)
    }
}

/// The cross kernel k(theta, nu) of one material, tabulated once (physics.md 4.2).
///
/// Build cost about 0.35 ms, evaluation about 17 ns (see
/// docs/laws/nonlocal-kernel.md). k depends on nu only: the displacement is `P k / (E R)`.
#[derive(Clone, Debug)]
pub struct CrossKernel {
    nu: Real,
    /// C0 / (8 pi): coefficient of 1/s in k.
    c0_8pi: Real,
    /// C1 / (4 pi): coefficient of -ln s in k.
    c1_4pi: Real,
    /// cos(THETA_MIN_DEG).
    cos_max: Real,
    /// T(s) / (4 pi) on [s_min, 1].
    table: PiecewisePoly<TABLE_COEFFS>,
    /// Value returned below the minimum angle.
    at_clamp: KernelValue,
    /// Exact remainder, for [`CrossKernel::eval_exact`].
    remainder: Remainder,
    fractions: ModeFractions,
}

impl CrossKernel {
    /// Builds the kernel table for Poisson ratio `nu`.
    ///
    /// # Panics
    /// If `nu` is outside (-1, 0.5].
    pub fn new(nu: Real) -> Self {
        let fractions = ModeFractions::new(nu);
        let remainder = Remainder::new(&fractions);
        let s_min = (0.5 * THETA_MIN_DEG.to_radians()).sin();
        let table = PiecewisePoly::interpolate(s_min, 1.0, TABLE_PANELS, |s| {
            smooth_part(&fractions, nu, s, remainder.eval(s)).0 / (4.0 * PI)
        });
        let mut kernel = Self {
            nu,
            c0_8pi: fractions.c0 / (8.0 * PI),
            c1_4pi: fractions.c1() / (4.0 * PI),
            cos_max: THETA_MIN_DEG.to_radians().cos(),
            table,
            at_clamp: KernelValue {
                k: 0.0,
                dk_dcos: 0.0,
                clamped: true,
            },
            remainder,
            fractions,
        };
        kernel.at_clamp.k = kernel.eval_s(s_min).0;
        kernel
    }

    /// The Poisson ratio the kernel was built for.
    pub fn nu(&self) -> Real {
        self.nu
    }

    /// `cos(THETA_MIN_DEG)`: above it [`CrossKernel::eval`] clamps.
    pub fn cos_theta_max(&self) -> Real {
        self.cos_max
    }

    /// k and dk/d(cos theta) at `cos_theta`, the cosine of the angle at the particle centre
    /// between the point force and the point where the displacement is wanted.
    ///
    /// `cos_theta` below -1 (roundoff) is read as -1. Above `cos(THETA_MIN_DEG)` (including
    /// above 1) the result is the value at the minimum angle, `dk_dcos = 0`, `clamped = true`.
    /// NaN gives NaN. Accuracy against the exact series: 3e-12 absolute in k.
    #[inline]
    pub fn eval(&self, cos_theta: Real) -> KernelValue {
        if cos_theta > self.cos_max {
            return self.at_clamp;
        }
        let x = if cos_theta < -1.0 { -1.0 } else { cos_theta };
        let s = (0.5 * (1.0 - x)).sqrt();
        let (k, dk_ds, inv_s) = self.eval_s(s);
        KernelValue {
            k,
            // One division per evaluation, shared with k's 1/s term.
            dk_dcos: -0.25 * dk_ds * inv_s,
            clamped: false,
        }
    }

    /// k alone at `cos_theta`, and whether it was clamped: [`CrossKernel::eval`]'s `k` and
    /// `clamped`, the same bits, without the derivative (what a residual needs).
    #[inline]
    pub fn value(&self, cos_theta: Real) -> (Real, bool) {
        if cos_theta > self.cos_max {
            return (self.at_clamp.k, true);
        }
        let x = if cos_theta < -1.0 { -1.0 } else { cos_theta };
        let s = (0.5 * (1.0 - x)).sqrt();
        let k = self.c0_8pi * (1.0 / s) - self.c1_4pi * s.ln() + self.table.value(s);
        (k, false)
    }

    /// (k, dk/ds, 1/s) from the table, s = sin(theta/2) >= s_min.
    #[inline]
    fn eval_s(&self, s: Real) -> (Real, Real, Real) {
        let (t, dt) = self.table.eval(s);
        let inv_s = 1.0 / s;
        let k = self.c0_8pi * inv_s - self.c1_4pi * s.ln() + t;
        let dk_ds = -(self.c0_8pi * inv_s + self.c1_4pi) * inv_s + dt;
        (k, dk_ds, inv_s)
    }

    /// Reference evaluation without the table and without the small-angle clamp: the closed
    /// forms plus the exact remainder integral, about 1e-13 from the exact series for any
    /// theta > 0 (cos_theta < 1). Costs microseconds; meant for tests, table builds and
    /// diagnostics, never for the solver loop. `cos_theta` is clamped to [-1, 1]; at 1 it
    /// returns k = -infinity.
    pub fn eval_exact(&self, cos_theta: Real) -> KernelValue {
        let x = cos_theta.clamp(-1.0, 1.0);
        let s = (0.5 * (1.0 - x)).sqrt();
        let (t, dt) = smooth_part(&self.fractions, self.nu, s, self.remainder.eval(s));
        let c0 = self.fractions.c0;
        let c1 = self.fractions.c1();
        let k = (c0 / (2.0 * s) - c1 * s.ln() + t) / (4.0 * PI);
        let dk_ds = (-c0 / (2.0 * s * s) - c1 / s + dt) / (4.0 * PI);
        KernelValue {
            k,
            dk_dcos: -0.25 * dk_ds / s,
            clamped: false,
        }
    }
}

/// `(T(s), dT/ds)` with `T = 4 pi k - C0/(2s) + C1 ln s`, from the remainder `(R, dR/ds)`:
/// `T = Uhat_0 - C0 (1 + x) - C1 (x + ln(1+s)) + R`, `x = 1 - 2 s^2`. Smooth on [0, 1] except
/// for the weak `s^2 ln s` behaviour of R at s = 0.
pub(crate) fn smooth_part(
    fr: &ModeFractions,
    nu: Real,
    s: Real,
    (r, dr): (Real, Real),
) -> (Real, Real) {
    let c1 = fr.c1();
    let x = 1.0 - 2.0 * s * s;
    let t = -(1.0 - 2.0 * nu) - fr.c0 * (1.0 + x) - c1 * (x + s.ln_1p()) + r;
    let dt = 4.0 * s * (fr.c0 + c1) - c1 / (1.0 + s) + dr;
    (t, dt)
}
