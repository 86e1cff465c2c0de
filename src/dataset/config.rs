//! The dataset config (`configs/data/*.json`).

use crate::error::{Error, Result};
use crate::road::RoadConfig;
use crate::sensors::NoiseCase;
use crate::sim::{PlantKind, SpeedPoint, VehicleSource};
use serde::{Deserialize, Serialize};

/// Named input sets of CONVENTIONS.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum InputSet {
    /// The paper's five Table 1 inputs.
    #[serde(rename = "paper")]
    Paper,
    /// The five plus the four wheel accelerometers.
    #[serde(rename = "body+wheels")]
    BodyWheels,
    /// The paper's five and the measured speed `meas_speed_mps`.
    #[serde(rename = "paper+speed")]
    PaperSpeed,
    /// `body+wheels` and the measured speed.
    #[serde(rename = "body+wheels+speed")]
    BodyWheelsSpeed,
}

impl InputSet {
    /// Does the set include the wheel accelerometers?
    pub fn has_wheels(self) -> bool {
        matches!(self, InputSet::BodyWheels | InputSet::BodyWheelsSpeed)
    }

    /// Does the set include the measured speed?
    pub fn has_speed(self) -> bool {
        matches!(self, InputSet::PaperSpeed | InputSet::BodyWheelsSpeed)
    }
}

/// How windows are split into train / validation / test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SplitMode {
    /// Whole runs go to one split: no window of a test run is seen in training (default).
    #[default]
    ByRun,
    /// The paper's shuffled window split. Leaky: overlapping windows of the same run land
    /// in training and test, so test scores are optimistic.
    ShuffledWindows,
}

/// ± fractions by which each run's plant parameters are drawn uniformly around nominal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Randomization {
    #[serde(default)]
    pub sprung_mass_fraction: f64,
    #[serde(default)]
    pub roll_inertia_fraction: f64,
    #[serde(default)]
    pub pitch_inertia_fraction: f64,
    #[serde(default)]
    pub tire_stiffness_fraction: f64,
    #[serde(default)]
    pub spring_stiffness_fraction: f64,
    #[serde(default)]
    pub damping_fraction: f64,
}

fn default_runs() -> usize {
    1
}
fn default_plant() -> PlantKind {
    PlantKind::Nonlinear
}

/// One family of runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// A label for the manifest.
    pub name: String,
    /// Number of runs (each its own road and noise seed); default 1.
    #[serde(default = "default_runs")]
    pub runs: usize,
    /// Length of each run, s.
    pub duration_s: f64,
    /// Constant speed, km/h (or give `speed_range_kmh` or `speed_profile`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_kmh: Option<f64>,
    /// Each run's speed drawn uniformly from [lo, hi], km/h.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_range_kmh: Option<[f64; 2]>,
    /// A speed profile shared by all runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_profile: Option<Vec<SpeedPoint>>,
    /// Road synthesis (classes, segments); each run draws its own road.
    #[serde(default)]
    pub road: RoadConfig,
    /// The car; default the paper's Table 2 car.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<VehicleSource>,
    /// Plant; default nonlinear.
    #[serde(default = "default_plant")]
    pub plant: PlantKind,
    /// Sensor noise case; default none.
    #[serde(default)]
    pub noise: NoiseCase,
    /// Randomised plant parameters; default none.
    #[serde(default)]
    pub randomize: Randomization,
}

pub(crate) fn default_window() -> usize {
    120
}
pub(crate) fn default_one() -> usize {
    1
}
fn default_fraction() -> f64 {
    0.15
}
fn default_sample_rate() -> f64 {
    1000.0
}

/// A dataset config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Input set: `paper`, `body+wheels`, `paper+speed` or `body+wheels+speed`.
    pub input_set: InputSet,
    /// Samples per window (at the window's rate); default 120 (Table 5).
    #[serde(default = "default_window")]
    pub window: usize,
    /// Step between consecutive windows' last samples, in plant samples; default 1.
    #[serde(default = "default_one")]
    pub stride: usize,
    /// A window takes every `decimation`-th sample (after a causal anti-alias low-pass),
    /// so it sees `window·decimation` plant samples back; default 1.
    #[serde(default = "default_one")]
    pub decimation: usize,
    /// Plant and storage rate, Hz; default 1000.
    #[serde(default = "default_sample_rate")]
    pub sample_rate_hz: f64,
    /// Families of runs.
    pub scenarios: Vec<Scenario>,
    /// Share of runs held out for validation; default 0.15.
    #[serde(default = "default_fraction")]
    pub validation_fraction: f64,
    /// Share of runs held out for test; default 0.15.
    #[serde(default = "default_fraction")]
    pub test_fraction: f64,
    /// Split mode; default by-run.
    #[serde(default)]
    pub split: SplitMode,
    /// Seed of roads, noise, parameter draws and the split.
    pub seed: u64,
}

impl DataConfig {
    /// Read and validate a dataset config; vehicle paths are resolved from its folder.
    pub fn load(path: &std::path::Path) -> Result<DataConfig> {
        let mut config: DataConfig = crate::io::read_json(path)?;
        let base = path.parent().unwrap_or(std::path::Path::new("."));
        for s in &mut config.scenarios {
            if let Some(v) = &s.vehicle {
                let mut sim = crate::sim::SimConfig {
                    vehicle: v.clone(),
                    ..serde_json::from_str("{\"speed_kmh\": 1}").expect("minimal config")
                };
                sim.resolve_vehicle(base)?;
                s.vehicle = Some(sim.vehicle);
            }
        }
        config.validate(&path.display().to_string())?;
        Ok(config)
    }

    /// Check every field.
    pub fn validate(&self, place: &str) -> Result<()> {
        let field = |name: &str, msg: String| Error::field(format!("{place}: field {name}"), msg);
        if self.stride == 0 {
            return Err(field("stride", "must be at least 1".into()));
        }
        use crate::error::{check_count, check_positive};
        check_positive(place, "sample_rate_hz", self.sample_rate_hz, 100_000.0)?;
        check_count(place, "window", self.window, 1, 100_000)?;
        check_count(place, "decimation", self.decimation, 1, 1000)?;
        for (name, v) in [
            ("validation_fraction", self.validation_fraction),
            ("test_fraction", self.test_fraction),
        ] {
            if !(0.0..1.0).contains(&v) {
                return Err(field(name, format!("must lie in [0, 1), got {v}")));
            }
        }
        if self.validation_fraction + self.test_fraction >= 1.0 {
            return Err(field(
                "test_fraction",
                "validation and test fractions leave no training runs".into(),
            ));
        }
        if self.scenarios.is_empty() {
            return Err(field("scenarios", "needs at least one scenario".into()));
        }
        // The whole dataset is held in memory: at most 2·10⁹ samples (≈ 100 GB of f32 rows).
        let samples: f64 = self
            .scenarios
            .iter()
            .map(|s| s.runs as f64 * s.duration_s * self.sample_rate_hz)
            .sum();
        if !(samples <= 2e9) {
            return Err(field(
                "scenarios",
                format!(
                    "runs × duration_s × sample_rate_hz is {samples:.3e} samples; at most 2e9 fit in memory"
                ),
            ));
        }
        for (i, s) in self.scenarios.iter().enumerate() {
            let f = |n: &str, m: String| field(&format!("scenarios[{i}].{n}"), m);
            let at = format!("{place}: scenarios[{i}]");
            check_count(&at, "runs", s.runs, 1, 100_000)?;
            check_positive(&at, "duration_s", s.duration_s, 3600.0)?;
            let samples = s.duration_s * self.sample_rate_hz;
            if ((self.window - 1) * self.decimation) as f64 >= samples {
                return Err(field(
                    "window",
                    format!(
                        "{} samples (× decimation {}) do not fit in the {} s runs of scenarios[{i}] ({samples:.0} samples)",
                        self.window, self.decimation, s.duration_s
                    ),
                ));
            }
            let given = [
                s.speed_kmh.is_some(),
                s.speed_range_kmh.is_some(),
                s.speed_profile.is_some(),
            ];
            if given.iter().filter(|g| **g).count() != 1 {
                return Err(f(
                    "speed_kmh",
                    "give exactly one of speed_kmh, speed_range_kmh, speed_profile".into(),
                ));
            }
            if let Some([lo, hi]) = s.speed_range_kmh
                && !(lo > 0.0 && hi >= lo && hi.is_finite())
            {
                return Err(f(
                    "speed_range_kmh",
                    format!("needs 0 < lo ≤ hi, got [{lo}, {hi}]"),
                ));
            }
            let r = &s.randomize;
            for (n, v) in [
                ("sprung_mass_fraction", r.sprung_mass_fraction),
                ("roll_inertia_fraction", r.roll_inertia_fraction),
                ("pitch_inertia_fraction", r.pitch_inertia_fraction),
                ("tire_stiffness_fraction", r.tire_stiffness_fraction),
                ("spring_stiffness_fraction", r.spring_stiffness_fraction),
                ("damping_fraction", r.damping_fraction),
            ] {
                if !(0.0..0.9).contains(&v) {
                    return Err(f(
                        &format!("randomize.{n}"),
                        format!("must lie in [0, 0.9), got {v}"),
                    ));
                }
            }
            s.road
                .validate(&format!("{place}: field scenarios[{i}].road"))?;
        }
        Ok(())
    }

    /// Total number of runs.
    pub fn total_runs(&self) -> usize {
        self.scenarios.iter().map(|s| s.runs).sum()
    }
}
