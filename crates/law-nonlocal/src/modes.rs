//! Normal-pressure modes of a free linear-elastic sphere (physics.md 4.1) and the Legendre
//! machinery the kernel and self-term tables are built with.
//!
//! A surface pressure `p_n P_n(cos t)` (compressive positive, no shear) on a sphere of radius
//! R and Young modulus E gives the outward surface displacement `(R/E) Uhat_n(nu) p_n P_n(cos t)`.
//! The n = 1 mode carries the net force; for a particle in equilibrium it cancels identically,
//! so every series of this crate runs over n = 0, 2, 3, ... and [`uhat`] refuses n = 1.
//!
//! The point-force kernel needs `(2n+1) Uhat_n` ([`kernel_mode`]), a rational function of n.
//! Its exact partial fractions ([`ModeFractions`]) are what lets [`crate::kernel`] sum the
//! series in closed form plus one smooth integral instead of 10^5 terms.

use grainpress_core::Real;

/// Panics unless `nu` is a Poisson ratio of an isotropic solid, in (-1, 0.5].
pub(crate) fn assert_poisson_ratio(nu: Real) {
    assert!(
        nu > -1.0 && nu <= 0.5,
        "Poisson ratio nu = {nu} is outside (-1, 0.5]; the nonlocal kernel is defined only there"
    );
}

/// Radial response `Uhat_n(nu)` of the sphere to the pressure mode `P_n` (physics.md 4.1):
///
/// `Uhat_n = (1+nu)(2 n^2 nu - 2 n^2 - n nu - 2 nu + 1) / ((n-1)(n^2 + 2 n nu + n + nu + 1))`,
///
/// dimensionless (displacement `(R/E) Uhat_n p_n`). `Uhat_0 = -(1 - 2 nu)`, the uniform-pressure
/// result.
///
/// # Panics
/// For `n == 1`: the rigid-body mode that carries the net force has no static response, and no
/// series of this crate includes it. Callers skip it.
pub fn uhat(n: u32, nu: Real) -> Real {
    assert_ne!(
        n, 1,
        "Uhat_1 does not exist: the n = 1 mode carries the net force and is skipped"
    );
    let n = Real::from(n);
    (1.0 + nu) * (2.0 * n * n * nu - 2.0 * n * n - n * nu - 2.0 * nu + 1.0)
        / ((n - 1.0) * (n * n + 2.0 * n * nu + n + nu + 1.0))
}

/// Legendre coefficient of the point-force kernel, `(2n+1) Uhat_n(nu)`: the kernel is
/// `k = (1/(4 pi)) sum_{n != 1} kernel_mode(n) P_n(cos t)`.
///
/// # Panics
/// For `n == 1`, as [`uhat`].
pub fn kernel_mode(n: u32, nu: Real) -> Real {
    (2.0 * Real::from(n) + 1.0) * uhat(n, nu)
}

/// Exact partial fractions of the kernel's Legendre coefficients, for real n:
///
/// `(2n+1) Uhat_n = c0 + a/(n-1) + (b n + d)/((n - alpha)^2 + beta_sq)`.
///
/// The quadratic `n^2 + (2 nu + 1) n + nu + 1` has the roots `alpha +- sqrt(-beta_sq)`, with
/// `alpha = -(2 nu + 1)/2` and `beta_sq = (3 - 4 nu^2)/4` (complex roots for |nu| < sqrt(3)/2).
/// Asymptotically `(2n+1) Uhat_n = c0 + c1/n + c2/n^2 + O(n^-3)` with `c1 = a + b`
/// ([`ModeFractions::c1`], physics.md 4.2: `-2(1+nu)(1-2nu)^2`) and [`ModeFractions::c2`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModeFractions {
    /// `C0 = -4 (1 - nu^2)`, the limit of `(2n+1) Uhat_n`.
    pub c0: Real,
    /// Residue at the pole n = 1: `-(1 + nu)`.
    pub a: Real,
    /// Linear numerator coefficient over the quadratic: `(1+nu)(1 - 2(1-2nu)^2)`.
    pub b: Real,
    /// Constant numerator coefficient over the quadratic: `(1+nu)(2 + nu - 4 nu^2)`.
    pub d: Real,
    /// Real part of the quadratic's roots, `-(2 nu + 1)/2`.
    pub alpha: Real,
    /// `(3 - 4 nu^2)/4`: the squared imaginary part of the roots (negative for |nu| > sqrt(3)/2,
    /// where the roots are real).
    pub beta_sq: Real,
}

impl ModeFractions {
    /// The partial fractions for Poisson ratio `nu`.
    ///
    /// # Panics
    /// If `nu` is outside (-1, 0.5].
    pub fn new(nu: Real) -> Self {
        assert_poisson_ratio(nu);
        let c1 = -2.0 * (1.0 + nu) * (1.0 - 2.0 * nu).powi(2);
        let a = -(1.0 + nu);
        Self {
            c0: -4.0 * (1.0 - nu * nu),
            a,
            b: c1 - a,
            d: (1.0 + nu) * (2.0 + nu - 4.0 * nu * nu),
            alpha: -(2.0 * nu + 1.0) / 2.0,
            beta_sq: (3.0 - 4.0 * nu * nu) / 4.0,
        }
    }

    /// `C1 = -2 (1+nu)(1-2nu)^2`, the coefficient of 1/n in `(2n+1) Uhat_n`.
    pub fn c1(&self) -> Real {
        self.a + self.b
    }

    /// The coefficient of 1/n^2 in `(2n+1) Uhat_n`: `a + d - b (2 nu + 1) = a + d + 2 alpha b`.
    pub fn c2(&self) -> Real {
        self.a + self.d + 2.0 * self.alpha * self.b
    }

    /// `(2n+1) Uhat_n` from the partial fractions, for real `n != 1`.
    pub fn eval(&self, n: Real) -> Real {
        let q = (n - self.alpha).powi(2) + self.beta_sq;
        self.c0 + self.a / (n - 1.0) + (self.b * n + self.d) / q
    }
}

/// Legendre polynomial `P_n(x)` by the upward three-term recurrence
/// `(m+1) P_{m+1} = (2m+1) x P_m - m P_{m-1}`, stable for |x| <= 1.
pub fn legendre(n: usize, x: Real) -> Real {
    legendre_with_derivative(n, x).0
}

/// `(P_n(x), P_n'(x))`: the three-term recurrence for P and `P'_{m+1} = (m+1) P_m + x P'_m`
/// for the derivative, which (unlike `n (x P_n - P_{n-1})/(x^2 - 1)`) is regular at x = +-1.
pub fn legendre_with_derivative(n: usize, x: Real) -> (Real, Real) {
    let (mut p_prev, mut p) = (1.0, x);
    let mut dp = 1.0;
    if n == 0 {
        return (1.0, 0.0);
    }
    for m in 1..n {
        let mf = m as Real;
        let p_next = ((2.0 * mf + 1.0) * x * p - mf * p_prev) / (mf + 1.0);
        dp = (mf + 1.0) * p + x * dp;
        p_prev = p;
        p = p_next;
    }
    (p, dp)
}

/// `(sum_n c[n] P_n(x), sum_n c[n] P_n'(x))` by the same upward recurrences as
/// [`legendre_with_derivative`]; cost linear in `c.len()`.
pub fn legendre_series(c: &[Real], x: Real) -> (Real, Real) {
    let Some(&c0) = c.first() else {
        return (0.0, 0.0);
    };
    let (mut p_prev, mut p) = (1.0, x);
    let mut dp = 1.0;
    let mut value = c0;
    let mut deriv = 0.0;
    for (m, &cm) in c.iter().enumerate().skip(1) {
        value += cm * p;
        deriv += cm * dp;
        let mf = m as Real;
        let p_next = ((2.0 * mf + 1.0) * x * p - mf * p_prev) / (mf + 1.0);
        dp = (mf + 1.0) * p + x * dp;
        p_prev = p;
        p = p_next;
    }
    (value, deriv)
}

/// Nodes and weights of the n-point Gauss-Legendre rule on [-1, 1] (exact for polynomials of
/// degree 2n - 1), nodes in decreasing order. Newton iteration on `P_n` from the classical
/// cosine guesses; accurate to roundoff for the small n (up to a few hundred) used here.
///
/// # Panics
/// For `n == 0`.
pub fn gauss_legendre(n: usize) -> (Vec<Real>, Vec<Real>) {
    assert!(n > 0, "a Gauss rule needs at least one node");
    let nf = n as Real;
    let mut nodes = Vec::with_capacity(n);
    let mut weights = Vec::with_capacity(n);
    for i in 0..n {
        let mut z = (std::f64::consts::PI * (i as Real + 0.75) / (nf + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (p, d) = legendre_with_derivative(n, z);
            dp = d;
            let dz = p / d;
            z -= dz;
            if dz.abs() <= 4.0 * Real::EPSILON {
                dp = legendre_with_derivative(n, z).1;
                break;
            }
        }
        nodes.push(z);
        weights.push(2.0 / ((1.0 - z * z) * dp * dp));
    }
    (nodes, weights)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uhat_zero_is_uniform_pressure() {
        for nu in [0.0, 0.2, 0.35, 0.5] {
            assert!((uhat(0, nu) + (1.0 - 2.0 * nu)).abs() < 1e-15);
        }
    }

    #[test]
    fn partial_fractions_reproduce_the_modes() {
        for nu in [-0.95, -0.5, 0.0, 0.2, 0.35, 0.45, 0.5] {
            let f = ModeFractions::new(nu);
            for n in (0..200u32).filter(|&n| n != 1) {
                let exact = kernel_mode(n, nu);
                assert!((f.eval(Real::from(n)) - exact).abs() < 1e-12 * exact.abs().max(1.0));
            }
            let n: Real = 1e5;
            let r = kernel_mode(100_000, nu) - f.c0 - f.c1() / n;
            assert!(
                (r * n * n - f.c2()).abs() < 1e-3 * f.c2().abs().max(1.0),
                "nu {nu}"
            );
        }
    }

    #[test]
    fn legendre_endpoints_and_derivative() {
        for n in 0..60 {
            let (p, dp) = legendre_with_derivative(n, 1.0);
            let nf = n as Real;
            assert!((p - 1.0).abs() < 1e-13);
            assert!((dp - nf * (nf + 1.0) / 2.0).abs() < 1e-10 * (1.0 + nf * nf));
            let (pm, dpm) = legendre_with_derivative(n, -1.0);
            let sign = if n % 2 == 0 { 1.0 } else { -1.0 };
            assert!((pm - sign).abs() < 1e-13);
            assert!((dpm + sign * nf * (nf + 1.0) / 2.0).abs() < 1e-10 * (1.0 + nf * nf));
        }
        // P_5 closed form and its derivative
        let x: Real = 0.3;
        let p5 = (63.0 * x.powi(5) - 70.0 * x.powi(3) + 15.0 * x) / 8.0;
        let dp5 = (315.0 * x.powi(4) - 210.0 * x * x + 15.0) / 8.0;
        let (p, dp) = legendre_with_derivative(5, x);
        assert!((p - p5).abs() < 1e-15 && (dp - dp5).abs() < 1e-14);
        let (v, d) = legendre_series(&[0.0, 0.0, 0.0, 0.0, 0.0, 2.0], x);
        assert!((v - 2.0 * p5).abs() < 1e-15 && (d - 2.0 * dp5).abs() < 1e-14);
    }

    #[test]
    fn gauss_rule_integrates_polynomials() {
        for n in [1, 2, 7, 16, 40] {
            let (x, w) = gauss_legendre(n);
            for deg in 0..(2 * n) {
                let q: Real = x.iter().zip(&w).map(|(x, w)| w * x.powi(deg as i32)).sum();
                let exact = if deg % 2 == 0 {
                    2.0 / (deg as Real + 1.0)
                } else {
                    0.0
                };
                assert!((q - exact).abs() < 1e-14, "n {n} deg {deg}: {q} vs {exact}");
            }
        }
    }
}
