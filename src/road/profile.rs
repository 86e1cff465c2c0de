//! A two-track road profile, how it is made from a [`RoadConfig`], and its CSV file.

use super::iso8608::{self, Band, IsoSpectrum, RoadClass};
use crate::error::{Error, Result};
use crate::io::Table;
use crate::seeds::Purpose;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Left or right wheel track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Track {
    Left,
    Right,
}

/// A road: heights of the left and right tracks on an even grid starting at `x0_m`.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadProfile {
    /// Position of the first sample, m.
    pub x0_m: f64,
    /// Spacing of the samples, m.
    pub dx_m: f64,
    /// Left-track heights, m (positive up).
    pub left_m: Vec<f64>,
    /// Right-track heights, m.
    pub right_m: Vec<f64>,
}

/// One stretch of a (possibly non-stationary) road with its own ISO class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadSegment {
    /// ISO 8608 class `A`..`H`.
    pub class: RoadClass,
    /// Length of the stretch, m. Omitted on the last segment: it runs to the end of the road.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length_m: Option<f64>,
}

fn default_segments() -> Vec<RoadSegment> {
    vec![RoadSegment {
        class: RoadClass::C,
        length_m: None,
    }]
}
fn default_dx_m() -> f64 {
    0.05
}
fn default_waviness() -> f64 {
    2.0
}
fn default_band_min_cpm() -> f64 {
    0.011
}
fn default_band_max_cpm() -> f64 {
    2.83
}
fn default_transition_m() -> f64 {
    2.0
}

/// How to synthesise a road (the `road` object of a simulation config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadConfig {
    /// Stretches in driving order; default one class-C stretch.
    #[serde(default = "default_segments")]
    pub segments: Vec<RoadSegment>,
    /// Sample spacing, m; default 0.05.
    #[serde(default = "default_dx_m")]
    pub dx_m: f64,
    /// ISO 8608 waviness w (dimensionless); default 2.
    #[serde(default = "default_waviness")]
    pub waviness: f64,
    /// Lowest spatial frequency synthesised, cycle/m; default 0.011.
    #[serde(default = "default_band_min_cpm")]
    pub band_min_cpm: f64,
    /// Highest spatial frequency synthesised, cycle/m; default 2.83.
    #[serde(default = "default_band_max_cpm")]
    pub band_max_cpm: f64,
    /// Coherence of the right track with the left (0 independent, 1 identical), same at
    /// every frequency (dimensionless); default 0.
    #[serde(default)]
    pub track_coherence: f64,
    /// Length over which the roughness blends from one segment's class to the next, m;
    /// default 2. The profile itself is continuous: only its amplitude scale changes.
    #[serde(default = "default_transition_m")]
    pub transition_m: f64,
}

impl Default for RoadConfig {
    fn default() -> Self {
        RoadConfig {
            segments: default_segments(),
            dx_m: default_dx_m(),
            waviness: default_waviness(),
            band_min_cpm: default_band_min_cpm(),
            band_max_cpm: default_band_max_cpm(),
            track_coherence: 0.0,
            transition_m: default_transition_m(),
        }
    }
}

impl RoadConfig {
    /// A stationary road of one class with the defaults.
    pub fn stationary(class: RoadClass) -> Self {
        RoadConfig {
            segments: vec![RoadSegment {
                class,
                length_m: None,
            }],
            ..RoadConfig::default()
        }
    }

    /// Check every field; `place` prefixes messages (e.g. `configs/sim/c60.json: road`).
    pub fn validate(&self, place: &str) -> Result<()> {
        let field = |name: &str, msg: String| Error::field(format!("{place}.{name}"), msg);
        if !(self.dx_m.is_finite() && self.dx_m > 0.0) {
            return Err(field(
                "dx_m",
                format!("must be a positive length, got {}", self.dx_m),
            ));
        }
        if !(self.waviness.is_finite() && self.waviness > 0.0) {
            return Err(field(
                "waviness",
                format!("must be positive, got {}", self.waviness),
            ));
        }
        if !(self.band_min_cpm.is_finite() && self.band_min_cpm > 0.0) {
            return Err(field(
                "band_min_cpm",
                format!("must be positive, got {}", self.band_min_cpm),
            ));
        }
        if !(self.band_max_cpm.is_finite() && self.band_max_cpm > self.band_min_cpm) {
            return Err(field(
                "band_max_cpm",
                format!(
                    "must exceed band_min_cpm = {}, got {}",
                    self.band_min_cpm, self.band_max_cpm
                ),
            ));
        }
        if self.band_max_cpm >= 0.5 / self.dx_m {
            return Err(field(
                "dx_m",
                format!(
                    "{} m is too coarse for band_max_cpm = {} (needs dx_m < {})",
                    self.dx_m,
                    self.band_max_cpm,
                    0.5 / self.band_max_cpm
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.track_coherence) {
            return Err(field(
                "track_coherence",
                format!("must lie in [0, 1], got {}", self.track_coherence),
            ));
        }
        if !(self.transition_m.is_finite() && self.transition_m >= 0.0) {
            return Err(field(
                "transition_m",
                format!("must be ≥ 0, got {}", self.transition_m),
            ));
        }
        if self.segments.is_empty() {
            return Err(field("segments", "needs at least one segment".into()));
        }
        for (i, seg) in self.segments.iter().enumerate() {
            let last = i + 1 == self.segments.len();
            match seg.length_m {
                Some(l) if !(l.is_finite() && l > 0.0) => {
                    return Err(field(
                        &format!("segments[{i}].length_m"),
                        format!("must be positive, got {l}"),
                    ));
                }
                None if !last => {
                    return Err(field(
                        &format!("segments[{i}].length_m"),
                        "is required on every segment but the last".into(),
                    ));
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// Synthesise `length_m` of road from x = 0 with the seeded generator.
    /// Left and right tracks use independent phase streams of the same seed.
    pub fn synthesize(&self, length_m: f64, seed: u64) -> Result<RoadProfile> {
        if !(length_m.is_finite() && length_m > 0.0) {
            return Err(Error::Invalid(format!(
                "road length must be positive, got {length_m} m"
            )));
        }
        let count = (length_m / self.dx_m).ceil() as usize + 1;
        let unit = IsoSpectrum {
            gd_n0_m3: 1.0,
            waviness: self.waviness,
        };
        let band = Band {
            min_cpm: self.band_min_cpm,
            max_cpm: self.band_max_cpm,
        };
        let mut rng_left = crate::seeds::rng(seed, Purpose::RoadLeft, &[]);
        let mut rng_right = crate::seeds::rng(seed, Purpose::RoadRight, &[]);
        let left_unit = iso8608::synthesize(unit, band, self.dx_m, count, &mut rng_left)?;
        let independent = iso8608::synthesize(unit, band, self.dx_m, count, &mut rng_right)?;
        let c = self.track_coherence;
        let s = (1.0 - c * c).sqrt();
        let mut left_m = Vec::with_capacity(count);
        let mut right_m = Vec::with_capacity(count);
        for i in 0..count {
            let x = i as f64 * self.dx_m;
            let scale = self.amplitude_scale(x);
            left_m.push(scale * left_unit[i]);
            right_m.push(scale * (c * left_unit[i] + s * independent[i]));
        }
        Ok(RoadProfile {
            x0_m: 0.0,
            dx_m: self.dx_m,
            left_m,
            right_m,
        })
    }

    /// sqrt(Gd(n0)) at distance `x_m`, blended with a raised cosine across segment joins.
    fn amplitude_scale(&self, x_m: f64) -> f64 {
        let amp = |seg: &RoadSegment| seg.class.gd_n0_m3().sqrt();
        let mut boundary = 0.0;
        let mut scale = amp(&self.segments[0]);
        for pair in self.segments.windows(2) {
            boundary += pair[0].length_m.unwrap_or(f64::INFINITY);
            let half = 0.5 * self.transition_m;
            let (a, b) = (amp(&pair[0]), amp(&pair[1]));
            if x_m >= boundary + half {
                scale = b;
            } else if x_m > boundary - half && half > 0.0 {
                let u = (x_m - (boundary - half)) / self.transition_m;
                let w = 0.5 - 0.5 * (std::f64::consts::PI * u).cos();
                return a + (b - a) * w;
            } else {
                return scale;
            }
        }
        scale
    }
}

/// The **Catmull-Rom** interpolant of the samples `z` between `z[i]` and `z[i + 1]` at the
/// fraction `t ∈ [0, 1)`: height and slope per sample spacing.
///
/// A cubic Hermite segment whose tangent at each sample is the central difference
/// `(z[i+1] − z[i−1])/2` (one-sided at the ends), so the slope is continuous at every sample.
/// The plant's tyres see the road's slope through their damping (`c_t·v·dz/dx`): the linear
/// interpolation used until 2026-12-24 made that slope jump at every sample (every 5 cm), an
/// impulse train no real road has (a tyre envelops the road over its contact patch). Its
/// pulses fall inside the 1 ms integration steps at a phase that moves with the speed, and
/// where that phase sweeps slowly (58, 62, 70 km/h on the 5 cm grid) the plant's response to
/// them reached the body and wheels as a slow warp force no estimator could follow: the default
/// DKF-UI 224.5 N at 58 km/h and 126.0 N at 70 km/h against 47.5 N at 60 km/h, where 5 cm is
/// exactly three steps (tuning seeds 1001–1005; BENCHMARKS.md, "The road between its samples"). The interpolant passes
/// through every sample and reproduces quadratics, so the road's spectrum is unchanged where
/// the grid resolves it.
pub fn catmull_rom(z: &[f64], i: usize, t: f64) -> (f64, f64) {
    let n = z.len();
    let tangent = |k: usize| -> f64 {
        if k == 0 {
            z[1] - z[0]
        } else if k + 1 >= n {
            z[n - 1] - z[n - 2]
        } else {
            0.5 * (z[k + 1] - z[k - 1])
        }
    };
    let (z0, z1, m0, m1) = (z[i], z[i + 1], tangent(i), tangent(i + 1));
    let (t2, t3) = (t * t, t * t * t);
    let height = (2.0 * t3 - 3.0 * t2 + 1.0) * z0
        + (t3 - 2.0 * t2 + t) * m0
        + (3.0 * t2 - 2.0 * t3) * z1
        + (t3 - t2) * m1;
    let slope = (6.0 * t2 - 6.0 * t) * z0
        + (3.0 * t2 - 4.0 * t + 1.0) * m0
        + (6.0 * t - 6.0 * t2) * z1
        + (3.0 * t2 - 2.0 * t) * m1;
    (height, slope)
}

impl RoadProfile {
    /// Number of samples per track.
    pub fn len(&self) -> usize {
        self.left_m.len()
    }

    /// True when the profile has no samples.
    pub fn is_empty(&self) -> bool {
        self.left_m.is_empty()
    }

    /// Position of the last sample, m.
    pub fn x_end_m(&self) -> f64 {
        self.x0_m + (self.len().saturating_sub(1)) as f64 * self.dx_m
    }

    /// Height of `track` at `x_m`, clamped to the ends, m: the Catmull-Rom interpolant of the
    /// samples ([`catmull_rom`]).
    pub fn height_m(&self, track: Track, x_m: f64) -> f64 {
        self.height_and_slope(track, x_m).0
    }

    /// Slope dz/dx of `track` at `x_m`, of the same interpolant (0 beyond the ends).
    pub fn slope(&self, track: Track, x_m: f64) -> f64 {
        self.height_and_slope(track, x_m).1
    }

    /// Height and slope at once: the plant needs both at every wheel and stage, and the
    /// interpolant gives them together.
    pub fn height_and_slope(&self, track: Track, x_m: f64) -> (f64, f64) {
        let z = self.track(track);
        let u_raw = (x_m - self.x0_m) / self.dx_m;
        let u = u_raw.max(0.0);
        let i = u.floor() as usize;
        if i + 1 >= z.len() {
            return (*z.last().unwrap_or(&0.0), 0.0);
        }
        let (height, slope) = catmull_rom(z, i, u - i as f64);
        (height, if u_raw < 0.0 { 0.0 } else { slope / self.dx_m })
    }

    fn track(&self, track: Track) -> &[f64] {
        match track {
            Track::Left => &self.left_m,
            Track::Right => &self.right_m,
        }
    }

    /// The profile as a table `x_m, z_left_m, z_right_m`.
    pub fn to_table(&self) -> Table {
        let mut t = Table::new();
        t.push(
            "x_m",
            (0..self.len())
                .map(|i| self.x0_m + i as f64 * self.dx_m)
                .collect(),
        );
        t.push("z_left_m", self.left_m.clone());
        t.push("z_right_m", self.right_m.clone());
        t
    }

    /// Read a road CSV: exactly the columns `x_m,z_left_m,z_right_m`, x increasing evenly.
    pub fn read_csv(path: &Path) -> Result<RoadProfile> {
        let table = Table::read_csv(path)?;
        let expected = ["x_m", "z_left_m", "z_right_m"];
        if table.names() != expected {
            return Err(Error::line(
                path,
                1,
                format!(
                    "a road file has the columns x_m,z_left_m,z_right_m; found {}",
                    table.names().join(",")
                ),
            ));
        }
        let x = table.column("x_m", "")?;
        if x.len() < 2 {
            return Err(Error::Invalid(format!(
                "{}: a road file needs at least two rows, found {}",
                path.display(),
                x.len()
            )));
        }
        // Order first, then spacing: a swapped row is reported as out of order.
        for i in 1..x.len() {
            if x[i] <= x[i - 1] {
                return Err(Error::line(
                    path,
                    i + 2,
                    format!("x_m must increase: {} follows {}", x[i], x[i - 1]),
                ));
            }
        }
        let dx = x[1] - x[0];
        for i in 1..x.len() {
            let step = x[i] - x[i - 1];
            if (step - dx).abs() > 1e-6 * dx {
                return Err(Error::line(
                    path,
                    i + 2,
                    format!(
                        "x_m must be evenly spaced: step {step} differs from the first step {dx}"
                    ),
                ));
            }
        }
        Ok(RoadProfile {
            x0_m: x[0],
            dx_m: (x[x.len() - 1] - x[0]) / (x.len() - 1) as f64,
            left_m: table.column("z_left_m", "")?.to_vec(),
            right_m: table.column("z_right_m", "")?.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_passes_through_the_samples_and_is_clamped() {
        let road = RoadProfile {
            x0_m: 1.0,
            dx_m: 0.5,
            left_m: vec![0.0, 1.0, 3.0],
            right_m: vec![0.0; 3],
        };
        assert_eq!(road.height_m(Track::Left, 1.0), 0.0);
        assert_eq!(road.height_m(Track::Left, 1.5), 1.0);
        assert_eq!(road.height_m(Track::Left, 0.0), 0.0);
        assert_eq!(road.height_m(Track::Left, 9.0), 3.0);
        assert_eq!(road.slope(Track::Left, 9.0), 0.0);
        assert_eq!(road.x_end_m(), 2.0);
        // Hermite segment 0 with tangents 1 (one-sided) and 1.5 (central), per sample, at
        // t = 1/2: (z0 + z1)/2 + (m0 − m1)/8 = 0.5 − 0.0625.
        assert!((road.height_m(Track::Left, 1.25) - 0.4375).abs() < 1e-15);
    }

    /// A sinusoid sampled on the grid: the interpolant's height and slope against the
    /// analytic ones, and their convergence as the grid is refined (cubic Hermite with
    /// central-difference tangents is third order: halving the spacing divides the error by
    /// about 8).
    #[test]
    fn the_interpolant_converges_to_a_smooth_road_at_third_order() {
        let k = std::f64::consts::TAU / 1.0; // 1 m wavelength
        let err = |dx: f64| -> (f64, f64) {
            let n = (4.0 / dx) as usize + 1;
            let z: Vec<f64> = (0..n).map(|i| (k * i as f64 * dx).sin()).collect();
            let road = RoadProfile {
                x0_m: 0.0,
                dx_m: dx,
                left_m: z.clone(),
                right_m: z,
            };
            let (mut eh, mut es) = (0.0f64, 0.0f64);
            for j in 0..2000 {
                let x = 1.0 + 2.0 * j as f64 / 2000.0;
                eh = eh.max((road.height_m(Track::Left, x) - (k * x).sin()).abs());
                es = es.max((road.slope(Track::Left, x) - k * (k * x).cos()).abs() / k);
            }
            (eh, es)
        };
        let (h1, s1) = err(0.05);
        let (h2, s2) = err(0.025);
        assert!(h1 < 5e-3 && s1 < 2e-2, "height {h1}, slope {s1}");
        assert!(h1 / h2 > 6.0, "height error {h1} → {h2}");
        assert!(s1 / s2 > 3.5, "slope error {s1} → {s2}");
    }

    #[test]
    fn height_and_slope_together_are_the_two_apart() {
        let road = RoadProfile {
            x0_m: 1.0,
            dx_m: 0.05,
            left_m: (0..30).map(|i| ((i * 31) % 7) as f64 * 1e-3).collect(),
            right_m: vec![0.0; 30],
        };
        for j in 0..400 {
            let x = 0.5 + j as f64 * 0.0071;
            let (h, s) = road.height_and_slope(Track::Left, x);
            assert_eq!(
                h.to_bits(),
                road.height_m(Track::Left, x).to_bits(),
                "height at {x}"
            );
            assert_eq!(
                s.to_bits(),
                road.slope(Track::Left, x).to_bits(),
                "slope at {x}"
            );
        }
    }

    /// The slope is continuous across every sample (the linear interpolation's jumped by the
    /// change of the chord's slope) and is the height's derivative.
    #[test]
    fn the_slope_is_continuous_and_the_heights_derivative() {
        let z: Vec<f64> = (0..40).map(|i| ((i * 7919) % 13) as f64 * 1e-3).collect();
        let road = RoadProfile {
            x0_m: 0.0,
            dx_m: 0.05,
            left_m: z.clone(),
            right_m: z,
        };
        for i in 1..38 {
            let x = i as f64 * 0.05;
            let (below, above) = (
                road.slope(Track::Left, x - 1e-9),
                road.slope(Track::Left, x + 1e-9),
            );
            assert!(
                (below - above).abs() < 1e-5,
                "slope jumps at {x}: {below} vs {above}"
            );
            let mid = x + 0.0173;
            let h = 1e-6;
            let fd = (road.height_m(Track::Left, mid + h) - road.height_m(Track::Left, mid - h))
                / (2.0 * h);
            assert!(
                (fd - road.slope(Track::Left, mid)).abs() < 1e-6,
                "at {mid}: {fd}"
            );
        }
    }

    #[test]
    fn segments_blend_without_steps() {
        let cfg = RoadConfig {
            segments: vec![
                RoadSegment {
                    class: RoadClass::C,
                    length_m: Some(30.0),
                },
                RoadSegment {
                    class: RoadClass::D,
                    length_m: Some(80.0),
                },
                RoadSegment {
                    class: RoadClass::C,
                    length_m: None,
                },
            ],
            ..RoadConfig::default()
        };
        cfg.validate("test").unwrap();
        let (c, d) = (
            RoadClass::C.gd_n0_m3().sqrt(),
            RoadClass::D.gd_n0_m3().sqrt(),
        );
        assert!((cfg.amplitude_scale(10.0) - c).abs() < 1e-15);
        assert!((cfg.amplitude_scale(60.0) - d).abs() < 1e-15);
        assert!((cfg.amplitude_scale(200.0) - c).abs() < 1e-15);
        // Continuous scale: no jump larger than the raised-cosine slope allows.
        let mut prev = cfg.amplitude_scale(0.0);
        for i in 1..4000 {
            let s = cfg.amplitude_scale(i as f64 * 0.05);
            assert!(
                (s - prev).abs() < (d - c) * 0.05,
                "jump at x = {}",
                i as f64 * 0.05
            );
            prev = s;
        }
    }

    #[test]
    fn a_middle_segment_without_length_is_an_error() {
        let cfg = RoadConfig {
            segments: vec![
                RoadSegment {
                    class: RoadClass::C,
                    length_m: None,
                },
                RoadSegment {
                    class: RoadClass::D,
                    length_m: None,
                },
            ],
            ..RoadConfig::default()
        };
        let err = cfg.validate("x.json: road").unwrap_err().to_string();
        assert!(err.contains("segments[0].length_m"), "{err}");
    }
}
