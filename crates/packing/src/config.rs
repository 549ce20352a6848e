//! Configuration of a deposition: the `[packing]` table of a run configuration.
//!
//! The radius distribution is written inline, e.g.
//! `radius = { distribution = "lognormal", median = 1.25e-4, sigma = 0.2, min = 0.8e-4 }`.
//! It is read into the flat [`RadiusSpec`] (one optional field per parameter, unknown fields
//! rejected) rather than an internally tagged enum: serde's internal tagging buffers the table
//! and loses the line and column of type errors (STYLE.md). [`RadiusSpec::distribution`] turns
//! it into the typed [`RadiusDistribution`], with errors naming the field and value.

use grainpress_core::{InvalidParameter, Real, require_positive};
use serde::{Deserialize, Serialize};

use crate::PackingError;

/// Default cap on rolling events per sphere ([`DepositionConfig::max_rolling_events`]).
pub const DEFAULT_MAX_ROLLING_EVENTS: usize = 500;

/// Parameters of a ballistic deposition (the `[packing]` table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepositionConfig {
    /// Number of spheres to deposit.
    pub count: usize,
    /// Radius of the cylindrical die, in metres.
    pub die_radius: Real,
    /// Seed of the random generator (ChaCha8): same seed, bitwise identical bed.
    pub seed: u64,
    /// Sphere radius distribution.
    pub radius: RadiusSpec,
    /// Cap on rolling events (contacts gained or lost) per sphere; a sphere that reaches it is
    /// frozen where it is, overlap-free but possibly not stable, and counted in
    /// [`crate::DepositionStats::capped`]. Optional, default 500.
    #[serde(default = "default_max_rolling_events")]
    pub max_rolling_events: usize,
}

fn default_max_rolling_events() -> usize {
    DEFAULT_MAX_ROLLING_EVENTS
}

/// Name of a radius distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistributionKind {
    /// Every sphere has radius `value`.
    Monodisperse,
    /// Radius uniform in `[min, max]`.
    Uniform,
    /// `ln r` normal with mean `ln median` and standard deviation `sigma`, optionally
    /// truncated to `[min, max]` (values outside are redrawn).
    Lognormal,
}

impl DistributionKind {
    fn name(self) -> &'static str {
        match self {
            Self::Monodisperse => "monodisperse",
            Self::Uniform => "uniform",
            Self::Lognormal => "lognormal",
        }
    }
}

/// The radius table as written in a configuration, in metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RadiusSpec {
    /// Which distribution.
    pub distribution: DistributionKind,
    /// Radius of a monodisperse bed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<Real>,
    /// Smallest radius (uniform: required; lognormal: optional truncation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<Real>,
    /// Largest radius (uniform: required; lognormal: optional truncation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<Real>,
    /// Median radius of a lognormal distribution.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub median: Option<Real>,
    /// Standard deviation of `ln r` of a lognormal distribution.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma: Option<Real>,
}

/// A validated radius distribution, in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RadiusDistribution {
    /// Every sphere has this radius.
    Monodisperse(Real),
    /// Uniform in `[min, max]`.
    Uniform {
        /// Smallest radius.
        min: Real,
        /// Largest radius.
        max: Real,
    },
    /// Lognormal with `median` and `sigma` (of `ln r`), truncated to `[min, max]`.
    Lognormal {
        /// Median radius.
        median: Real,
        /// Standard deviation of `ln r`.
        sigma: Real,
        /// Lower truncation (0 when none).
        min: Real,
        /// Upper truncation (infinity when none).
        max: Real,
    },
}

impl RadiusDistribution {
    /// Largest radius the distribution can produce (infinite for an untruncated lognormal).
    pub fn max_radius(&self) -> Real {
        match *self {
            Self::Monodisperse(v) => v,
            Self::Uniform { max, .. } | Self::Lognormal { max, .. } => max,
        }
    }

    /// Mean radius (exact for the monodisperse and uniform cases, and for an untruncated
    /// lognormal; the truncated lognormal uses the untruncated mean).
    pub fn nominal_mean(&self) -> Real {
        match *self {
            Self::Monodisperse(v) => v,
            Self::Uniform { min, max } => 0.5 * (min + max),
            Self::Lognormal { median, sigma, .. } => median * (0.5 * sigma * sigma).exp(),
        }
    }
}

impl RadiusSpec {
    /// A monodisperse spec.
    pub fn monodisperse(value: Real) -> Self {
        Self::from(RadiusDistribution::Monodisperse(value))
    }

    /// Checks the fields against the distribution and returns the typed distribution.
    pub fn distribution(&self) -> Result<RadiusDistribution, PackingError> {
        let kind = self.distribution;
        let allowed: &[&str] = match kind {
            DistributionKind::Monodisperse => &["value"],
            DistributionKind::Uniform => &["min", "max"],
            DistributionKind::Lognormal => &["median", "sigma", "min", "max"],
        };
        let fields = [
            ("value", self.value),
            ("min", self.min),
            ("max", self.max),
            ("median", self.median),
            ("sigma", self.sigma),
        ];
        for (name, v) in fields {
            if let Some(v) = v
                && !allowed.contains(&name)
            {
                return Err(invalid(
                    name,
                    v,
                    format!(
                        "distribution \"{}\" does not use `{name}`; it takes {}",
                        kind.name(),
                        allowed.join(", ")
                    ),
                ));
            }
        }
        let need = |name: &str, v: Option<Real>| -> Result<Real, PackingError> {
            let v = v.ok_or_else(|| {
                invalid(
                    name,
                    Real::NAN,
                    format!(
                        "distribution \"{}\" requires `{name}` (missing)",
                        kind.name()
                    ),
                )
            })?;
            positive(name, v)
        };
        let dist = match kind {
            DistributionKind::Monodisperse => {
                RadiusDistribution::Monodisperse(need("value", self.value)?)
            }
            DistributionKind::Uniform => {
                let min = need("min", self.min)?;
                let max = need("max", self.max)?;
                if max < min {
                    return Err(invalid(
                        "max",
                        max,
                        format!("expected max >= min = {min:e}"),
                    ));
                }
                RadiusDistribution::Uniform { min, max }
            }
            DistributionKind::Lognormal => {
                let median = need("median", self.median)?;
                let sigma = self.sigma.ok_or_else(|| {
                    invalid(
                        "sigma",
                        Real::NAN,
                        "distribution \"lognormal\" requires `sigma` (missing)",
                    )
                })?;
                if !(sigma.is_finite() && sigma >= 0.0) {
                    return Err(invalid("sigma", sigma, "expected a finite number >= 0"));
                }
                let min = match self.min {
                    Some(v) => positive("min", v)?,
                    None => 0.0,
                };
                let max = match self.max {
                    Some(v) => positive("max", v)?,
                    None => Real::INFINITY,
                };
                if max <= min {
                    return Err(invalid("max", max, format!("expected max > min = {min:e}")));
                }
                // Truncation redraws out-of-range samples: demand a reasonable acceptance rate.
                let p = lognormal_mass(median, sigma, min, max);
                if p < 1e-3 {
                    return Err(invalid(
                        if min > median { "min" } else { "max" },
                        if min > median { min } else { max },
                        format!(
                            "[min, max] holds only {p:.2e} of the lognormal distribution; \
                             widen it or move the median inside"
                        ),
                    ));
                }
                RadiusDistribution::Lognormal {
                    median,
                    sigma,
                    min,
                    max,
                }
            }
        };
        Ok(dist)
    }
}

impl From<RadiusDistribution> for RadiusSpec {
    fn from(d: RadiusDistribution) -> Self {
        let mut s = Self {
            distribution: DistributionKind::Monodisperse,
            value: None,
            min: None,
            max: None,
            median: None,
            sigma: None,
        };
        match d {
            RadiusDistribution::Monodisperse(v) => s.value = Some(v),
            RadiusDistribution::Uniform { min, max } => {
                s.distribution = DistributionKind::Uniform;
                s.min = Some(min);
                s.max = Some(max);
            }
            RadiusDistribution::Lognormal {
                median,
                sigma,
                min,
                max,
            } => {
                s.distribution = DistributionKind::Lognormal;
                s.median = Some(median);
                s.sigma = Some(sigma);
                s.min = (min > 0.0).then_some(min);
                s.max = max.is_finite().then_some(max);
            }
        }
        s
    }
}

impl DepositionConfig {
    /// A monodisperse configuration with the default event cap.
    pub fn monodisperse(count: usize, radius: Real, die_radius: Real, seed: u64) -> Self {
        Self {
            count,
            die_radius,
            seed,
            radius: RadiusSpec::monodisperse(radius),
            max_rolling_events: DEFAULT_MAX_ROLLING_EVENTS,
        }
    }

    /// Checks every field; the error names the field (as `packing.<field>`) and its value.
    pub fn validate(&self) -> Result<RadiusDistribution, PackingError> {
        if self.count == 0 || u32::try_from(self.count).is_err() {
            return Err(PackingError::Config(InvalidParameter::new(
                "packing.count",
                self.count as Real,
                "expected between 1 and 4294967295 spheres",
            )));
        }
        require_positive("packing.die_radius", self.die_radius)?;
        if self.max_rolling_events == 0 {
            return Err(PackingError::Config(InvalidParameter::new(
                "packing.max_rolling_events",
                0.0,
                "expected at least 1",
            )));
        }
        let dist = self.radius.distribution()?;
        // An untruncated lognormal is checked at its median here, and per sample when drawn.
        let (field, rmax) = match dist {
            RadiusDistribution::Monodisperse(v) => ("value", v),
            RadiusDistribution::Uniform { max, .. } => ("max", max),
            RadiusDistribution::Lognormal { max, .. } if max.is_finite() => ("max", max),
            RadiusDistribution::Lognormal { median, .. } => ("median", median),
        };
        let limit = max_radius_for(self.die_radius);
        #[allow(clippy::neg_cmp_op_on_partial_ord)] // also rejects NaN
        if !(rmax < limit) {
            return Err(invalid(
                field,
                rmax,
                format!(
                    "the largest sphere must be smaller than half the die radius \
                     (die_radius = {:e})",
                    self.die_radius
                ),
            ));
        }
        Ok(dist)
    }
}

/// Largest radius a sphere may have in a die of `die_radius`: half of it.
pub(crate) fn max_radius_for(die_radius: Real) -> Real {
    0.5 * die_radius
}

fn invalid(field: &str, value: Real, expected: impl Into<String>) -> PackingError {
    PackingError::Config(InvalidParameter::new(
        format!("packing.radius.{field}"),
        value,
        expected,
    ))
}

fn positive(field: &str, v: Real) -> Result<Real, PackingError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, v, "expected a finite number > 0"))
    }
}

/// Probability that a lognormal(median, sigma) sample lies in `[min, max]`.
fn lognormal_mass(median: Real, sigma: Real, min: Real, max: Real) -> Real {
    if sigma == 0.0 {
        return if (min..=max).contains(&median) {
            1.0
        } else {
            0.0
        };
    }
    let cdf = |x: Real| {
        if x <= 0.0 {
            0.0
        } else if x.is_infinite() {
            1.0
        } else {
            0.5 * (1.0 + erf((x / median).ln() / (sigma * std::f64::consts::SQRT_2)))
        }
    };
    cdf(max) - cdf(min)
}

/// Error function, Abramowitz & Stegun 7.1.26 (absolute error < 1.5e-7), enough for the
/// acceptance-rate check.
fn erf(x: Real) -> Real {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0
        - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t
            + 0.254_829_592)
            * t
            * (-x * x).exp();
    y.copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(radius: &str) -> Result<DepositionConfig, toml::de::Error> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct File {
            packing: DepositionConfig,
        }
        let text =
            format!("[packing]\ncount = 100\ndie_radius = 5.0e-3\nseed = 1\nradius = {radius}\n");
        toml::from_str::<File>(&text).map(|f| f.packing)
    }

    #[test]
    fn the_three_documented_forms_parse_and_validate() {
        let m = cfg(r#"{ distribution = "monodisperse", value = 1.25e-4 }"#).unwrap();
        assert_eq!(
            m.validate().unwrap(),
            RadiusDistribution::Monodisperse(1.25e-4)
        );
        assert_eq!(m.max_rolling_events, DEFAULT_MAX_ROLLING_EVENTS);
        let u = cfg(r#"{ distribution = "uniform", min = 1.0e-4, max = 1.5e-4 }"#).unwrap();
        assert_eq!(
            u.validate().unwrap(),
            RadiusDistribution::Uniform {
                min: 1.0e-4,
                max: 1.5e-4
            }
        );
        let l = cfg(r#"{ distribution = "lognormal", median = 1.25e-4, sigma = 0.2, min = 0.8e-4, max = 2.0e-4 }"#)
            .unwrap();
        assert!(matches!(
            l.validate().unwrap(),
            RadiusDistribution::Lognormal { .. }
        ));
    }

    #[test]
    fn unknown_fields_are_rejected_with_their_position() {
        let err = cfg(r#"{ distribution = "monodisperse", valeu = 1.25e-4 }"#).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("valeu") && msg.contains("line 5"), "{msg}");
        let err = cfg(r#"{ distribution = "gaussian", value = 1.25e-4 }"#).unwrap_err();
        assert!(err.to_string().contains("gaussian"), "{err}");
    }

    #[test]
    fn validation_names_field_and_value() {
        let check = |radius: &str, field: &str, value: &str| {
            let err = cfg(radius).unwrap().validate().unwrap_err().to_string();
            assert!(err.contains(field) && err.contains(value), "{err}");
        };
        check(
            r#"{ distribution = "monodisperse", value = -1.0e-4 }"#,
            "packing.radius.value",
            "-0.0001",
        );
        check(
            r#"{ distribution = "monodisperse", min = 1.0e-4 }"#,
            "packing.radius.min",
            "does not use",
        );
        check(
            r#"{ distribution = "uniform", min = 2.0e-4, max = 1.0e-4 }"#,
            "packing.radius.max",
            "0.0001",
        );
        check(
            r#"{ distribution = "uniform", min = 1.0e-4 }"#,
            "packing.radius.max",
            "missing",
        );
        check(
            r#"{ distribution = "lognormal", median = 1.0e-4, sigma = -0.2 }"#,
            "packing.radius.sigma",
            "-0.2",
        );
        check(
            r#"{ distribution = "lognormal", median = 3.0e-3, sigma = 0.2 }"#,
            "packing.radius.median",
            "0.003",
        );
        check(
            r#"{ distribution = "lognormal", median = 1.0e-4, sigma = 0.1, min = 3.0e-4, max = 4.0e-4 }"#,
            "packing.radius.min",
            "0.0003",
        );
        check(
            r#"{ distribution = "monodisperse", value = 3.0e-3 }"#,
            "packing.radius.value",
            "half the die radius",
        );
        let mut c = cfg(r#"{ distribution = "monodisperse", value = 1.0e-4 }"#).unwrap();
        c.count = 0;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("packing.count = 0")
        );
        c.count = 10;
        c.die_radius = Real::NAN;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("packing.die_radius = NaN")
        );
    }

    #[test]
    fn spec_round_trips_through_the_typed_distribution() {
        for d in [
            RadiusDistribution::Monodisperse(1.0),
            RadiusDistribution::Uniform { min: 1.0, max: 2.0 },
            RadiusDistribution::Lognormal {
                median: 1.0,
                sigma: 0.2,
                min: 0.5,
                max: 2.0,
            },
        ] {
            assert_eq!(RadiusSpec::from(d).distribution().unwrap(), d);
        }
        assert!((erf(0.5) - 0.520_499_877_8).abs() < 2e-7);
        assert!((lognormal_mass(1.0, 0.2, 0.0, Real::INFINITY) - 1.0).abs() < 1e-12);
    }
}
