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
//! [`CrossKernel::new`] tabulates k itself on `s in [sin(THETA_MIN/2), 1]` as piecewise
//! Chebyshev interpolants of degree 8 stored as local monomials, on 8 panels per binade of s
//! (48 in all), so that the pole and the logarithm at s = 0 are resolved alike in every
//! binade; [`CrossKernel::value`] costs a square root and a Horner chain (the panel is read
//! off the bits of s), [`CrossKernel::eval`] a division and a second, interleaved chain more.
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
/// Panels of the table of k(s) in each binade [2^e, 2^(e+1)) of s, as a power of two: the
/// panel is then read off the leading bits of s's mantissa.
const LOG2_PANELS_PER_BINADE: u32 = 3;
/// Panels per binade, as a number (2^[`LOG2_PANELS_PER_BINADE`]).
const PANELS: Real = (1u64 << LOG2_PANELS_PER_BINADE) as Real;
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

/// `f` interpolated on `panels` uniform panels of [lo, hi] at the N Chebyshev points of each:
/// per panel, the ascending monomial coefficients of the interpolant in the panel's local
/// coordinate y in [-1, 1].
fn chebyshev_panels<const N: usize>(
    lo: Real,
    hi: Real,
    panels: usize,
    mut f: impl FnMut(Real) -> Real,
) -> Vec<[Real; N]> {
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
    (0..panels)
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
        .collect()
}

/// Piecewise polynomial of s on (0, 1] with panels graded by binade: each [2^e, 2^(e+1)),
/// from the binade of `lo` up to [1/2, 1], is cut into 2^[`LOG2_PANELS_PER_BINADE`] equal
/// panels, on each the local monomials of a Chebyshev interpolant ([`chebyshev_panels`]).
/// The panel and its local coordinate are read off the bits of s, without a logarithm or a
/// division, and a function with a pole or a logarithm at s = 0 is resolved to the same
/// relative accuracy in every binade.
#[derive(Clone, Debug)]
pub(crate) struct GradedPoly<const N: usize> {
    /// Exponent of the lowest binade.
    e_min: i32,
    coef: Vec<[Real; N]>,
}

impl<const N: usize> GradedPoly<N> {
    /// Interpolates `f` on the binades from that of `lo` (> 0) up to 1.
    pub(crate) fn interpolate(lo: Real, mut f: impl FnMut(Real) -> Real) -> Self {
        let e_min = exponent(lo);
        let coef = (e_min..0)
            .flat_map(|e| {
                let start = Real::powi(2.0, e);
                chebyshev_panels::<N>(start, 2.0 * start, 1 << LOG2_PANELS_PER_BINADE, &mut f)
            })
            .collect();
        Self { e_min, coef }
    }

    /// The panel of s, its local coordinate y in [-1, 1] and dy/ds. s = 1 is the top end of
    /// the last panel; NaN gives a NaN coordinate.
    #[inline]
    fn locate(&self, s: Real) -> (&[Real; N], Real, Real) {
        let e = exponent(s);
        if e >= 0 {
            // s = 1 (or NaN): the last panel, whose width is 2^-1 / PANELS.
            let last = &self.coef[self.coef.len() - 1];
            return (last, 1.0 + 4.0 * PANELS * (s - 1.0), 4.0 * PANELS);
        }
        debug_assert!(e >= self.e_min, "s = {s} below the table");
        let bits = s.to_bits();
        let mantissa = bits & ((1 << 52) - 1);
        let panel = (mantissa >> (52 - LOG2_PANELS_PER_BINADE)) as usize;
        // The fraction of the panel, exactly: the mantissa bits below the panel's.
        let within = (mantissa << LOG2_PANELS_PER_BINADE) & ((1 << 52) - 1);
        let t = Real::from_bits(within | 1.0_f64.to_bits()) - 1.0;
        let index = ((e - self.e_min).max(0) as usize) << LOG2_PANELS_PER_BINADE | panel;
        // dy/ds = 2 PANELS / 2^e, 2^-e exactly from its exponent bits.
        let inv_width = Real::from_bits(((1023 - e) as u64) << 52);
        (&self.coef[index], 2.0 * t - 1.0, 2.0 * PANELS * inv_width)
    }

    /// The top end of the panel that holds s (0 < s < 1): a table read only up to s needs
    /// the function up to there.
    pub(crate) fn panel_end(s: Real) -> Real {
        let start = Real::powi(2.0, exponent(s));
        let width = start / PANELS;
        start + width * (((s - start) / width).floor() + 1.0)
    }

    /// The value at s in [2^e_min, 1].
    #[inline]
    pub(crate) fn value(&self, s: Real) -> Real {
        let (c, y, _) = self.locate(s);
        horner_value(c, y)
    }

    /// Value and derivative at s in [2^e_min, 1]; the value has the bits of
    /// [`GradedPoly::value`]'s.
    #[inline]
    pub(crate) fn eval(&self, s: Real) -> (Real, Real) {
        let (c, y, dy_ds) = self.locate(s);
        let (v, d) = horner(c, y);
        (v, d * dy_ds)
    }
}

/// `sum c[j] y^j` and its derivative in y, by two interleaved Horner chains; the value has
/// the bits of [`horner_value`]'s.
#[inline]
fn horner<const N: usize>(c: &[Real; N], y: Real) -> (Real, Real) {
    let mut v = c[N - 1];
    let mut d = 0.0;
    for j in (0..N - 1).rev() {
        d = d * y + v;
        v = v * y + c[j];
    }
    (v, d)
}

/// `sum c[j] y^j` alone, by Horner's chain.
#[inline]
fn horner_value<const N: usize>(c: &[Real; N], y: Real) -> Real {
    let mut v = c[N - 1];
    for j in (0..N - 1).rev() {
        v = v * y + c[j];
    }
    v
}

/// The binary exponent of a positive normal number: s in [2^e, 2^(e+1)).
#[inline]
fn exponent(s: Real) -> i32 {
    ((s.to_bits() >> 52) & 0x7ff) as i32 - 1023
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
/// Build cost about 0.8 ms, evaluation about 13 ns, 8.5 ns for the value alone (see
/// docs/laws/nonlocal-kernel.md). k depends on nu only: the displacement is `P k / (E R)`.
#[derive(Clone, Debug)]
pub struct CrossKernel {
    nu: Real,
    /// cos(THETA_MIN_DEG).
    cos_max: Real,
    /// k(s) on [s_min, 1], pole and logarithm included.
    table: GradedPoly<TABLE_COEFFS>,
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
        let table = GradedPoly::interpolate(s_min, |s| {
            let t = smooth_part(&fractions, nu, s, remainder.eval(s)).0;
            (fractions.c0 / (2.0 * s) - fractions.c1() * s.ln() + t) / (4.0 * PI)
        });
        let mut kernel = Self {
            nu,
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
        kernel.at_clamp.k = kernel.table.eval(s_min).0;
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
        let (k, dk_ds) = self.table.eval(s);
        KernelValue {
            k,
            dk_dcos: -0.25 * dk_ds / s,
            clamped: false,
        }
    }

    /// k alone at `cos_theta`, and whether it was clamped: [`CrossKernel::eval`]'s `k` and
    /// `clamped`, the same bits, without the derivative (what a residual needs): a square
    /// root and one Horner chain.
    #[inline]
    pub fn value(&self, cos_theta: Real) -> (Real, bool) {
        if cos_theta > self.cos_max {
            return (self.at_clamp.k, true);
        }
        let x = if cos_theta < -1.0 { -1.0 } else { cos_theta };
        (self.table.value((0.5 * (1.0 - x)).sqrt()), false)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The top end of a panel, which the self term's table is built up to, is where the
    /// next panel of its binade begins (8 panels per binade).
    #[test]
    fn a_panel_ends_where_the_next_begins() {
        assert_eq!(GradedPoly::<9>::panel_end(0.6), 0.625);
        assert_eq!(GradedPoly::<9>::panel_end(0.5), 0.5625);
        assert_eq!(GradedPoly::<9>::panel_end(0.01), 0.0107421875);
    }

    /// A pole and a logarithm at 0, interpolated on the graded panels, to round-off in every
    /// binade: at the binades' and the panels' ends (where the bits of s change panel), in
    /// between, and at s = 1, with the derivative.
    #[test]
    fn graded_panels_resolve_a_pole_and_a_logarithm_in_every_binade() {
        let f = |s: Real| 1.0 / s - 3.0 * s.ln() + s * s;
        let df = |s: Real| -1.0 / (s * s) - 3.0 / s + 2.0 * s;
        let lo = 0.02;
        let table = GradedPoly::<TABLE_COEFFS>::interpolate(lo, f);
        let mut points: Vec<Real> = (0..=10_000)
            .map(|i| lo * (1.0 / lo).powf(Real::from(i) / 10_000.0))
            .collect();
        for e in -5..0 {
            for p in 0..8 {
                let edge = Real::powi(2.0, e) * (1.0 + Real::from(p) / 8.0);
                points.extend([edge, edge.next_down(), edge.next_up()]);
            }
        }
        points.push(1.0);
        let (mut worst, mut worst_d): (Real, Real) = (0.0, 0.0);
        for s in points.into_iter().filter(|&s| (lo..=1.0).contains(&s)) {
            let (v, d) = table.eval(s);
            assert_eq!(v.to_bits(), table.value(s).to_bits(), "s {s}");
            worst = worst.max((v - f(s)).abs() / f(s).abs());
            worst_d = worst_d.max((d - df(s)).abs() / df(s).abs());
        }
        assert!(worst < 1e-13, "value: {worst:e}");
        assert!(worst_d < 1e-10, "derivative: {worst_d:e}");
        assert!(table.value(Real::NAN).is_nan());
    }
}
