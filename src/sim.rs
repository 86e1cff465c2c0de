//! One simulation run: a car driven over a road at a speed profile, every signal of
//! CONVENTIONS.md recorded at the sample rate, plus the sensors' measurements.

use crate::error::{Error, Result};
use crate::io::{self, Table};
use crate::road::{RoadConfig, RoadProfile};
use crate::seeds::{self, Purpose};
use crate::sensors::{self, NoiseCase, SensorConfig, TrueSignals};
use crate::units;
use crate::vehicle::VehicleParams;
use crate::vehicle::linear::{PITCH, ROLL, ZS, zu_index};
use crate::vehicle::plant::{LinearPlant, NonlinearPlant, Plant, PlantSample, RoadInput};
pub use crate::vehicle::speed::{SpeedPoint, SpeedSchedule};
use crate::vehicle::tire::Mf52Tire;
use crate::wheel::{Wheel, wheel_column};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Which plant makes the ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantKind {
    /// The linear 7-DOF model.
    Linear,
    /// The nonlinear plant with MF 5.2 tyres (the default).
    Nonlinear,
}

/// The vehicle of a config: a path to a vehicle JSON (relative to the config's folder)
/// or the parameters inline (as run sidecars store them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum VehicleSource {
    Path(String),
    Inline(Box<VehicleParams>),
}

fn default_duration_s() -> f64 {
    9.0
}
fn default_sample_rate_hz() -> f64 {
    1000.0
}
fn default_vehicle() -> VehicleSource {
    VehicleSource::Inline(Box::new(VehicleParams::paper_sedan()))
}
fn default_plant() -> PlantKind {
    PlantKind::Nonlinear
}

/// A simulation config (`configs/sim/*.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Length of the run, s; default 9 (the paper).
    #[serde(default = "default_duration_s")]
    pub duration_s: f64,
    /// Integration and output rate, Hz; default 1000 (the paper's ode4 at 1 ms).
    #[serde(default = "default_sample_rate_hz")]
    pub sample_rate_hz: f64,
    /// Constant forward speed, km/h. Give this or `speed_profile`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_kmh: Option<f64>,
    /// Piecewise-linear speed over time (held after the last point).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_profile: Option<Vec<SpeedPoint>>,
    /// The road to synthesise (ignored when a road file is given).
    #[serde(default)]
    pub road: RoadConfig,
    /// The car; default the paper's Table 2 car.
    #[serde(default = "default_vehicle")]
    pub vehicle: VehicleSource,
    /// Plant making the ground truth.
    #[serde(default = "default_plant")]
    pub plant: PlantKind,
    /// Sensor noise case; default none.
    #[serde(default)]
    pub noise: NoiseCase,
    /// Sensor noise at this multiple of noise case 1's variances (case 2 = 4/3), instead of
    /// `noise`; default none (use `noise`). For noise sweeps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_scale: Option<f64>,
    /// Per delivered column (CONVENTIONS.md names), a factor on its noise variance after
    /// `noise` / `noise_scale`: a sensor noisier (or quieter) than the others; default none.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub noise_channel_scale: std::collections::BTreeMap<String, f64>,
    /// Filters of the IMU chain.
    #[serde(default)]
    pub sensors: SensorConfig,
    /// Seed of the road and the sensor noise; default 0.
    #[serde(default)]
    pub seed: u64,
}

impl SimConfig {
    /// The sensor-noise variances of this config: `noise_scale` × case 1 when given, else
    /// the `noise` case's.
    pub fn noise_variances(&self) -> crate::sensors::NoiseVariances {
        let mut v = match self.noise_scale {
            Some(scale) => NoiseCase::Case1.variances().scaled(scale),
            None => self.noise.variances(),
        };
        for (name, factor) in &self.noise_channel_scale {
            // Checked by `validate`: every name is a delivered column.
            let _ = v.scale_column(name, *factor);
        }
        v
    }

    /// Read a config file, or a run sidecar (whose `config` field is a config), resolve
    /// its vehicle file and validate it.
    pub fn load(path: &Path) -> Result<SimConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let value: serde_json::Value = io::parse_json(&text, path)?;
        let is_sidecar = value.get("roadsense_version").is_some() && value.get("config").is_some();
        let mut config: SimConfig = if is_sidecar {
            let sidecar: RunSidecar = io::parse_json(&text, path)?;
            sidecar.config
        } else {
            io::parse_json(&text, path)?
        };
        // A sidecar's paths are already relative to the working directory.
        if !is_sidecar {
            config.resolve_vehicle(path.parent().unwrap_or(Path::new(".")))?;
        }
        config.validate(&path.display().to_string())?;
        Ok(config)
    }

    /// Replace a vehicle path by the parameters it names (relative paths from `base`), and
    /// make the tyre file's path relative to the working directory.
    pub fn resolve_vehicle(&mut self, base: &Path) -> Result<()> {
        match &mut self.vehicle {
            VehicleSource::Path(p) => {
                let path: PathBuf = io::normalize(&base.join(&*p));
                let mut params: VehicleParams = io::read_json(&path)?;
                let vehicle_dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
                if let Some(n) = &mut params.nonlinear {
                    n.tire_file = io::normalize(&vehicle_dir.join(&n.tire_file))
                        .display()
                        .to_string();
                }
                params.validate(&path.display().to_string())?;
                self.vehicle = VehicleSource::Inline(Box::new(params));
            }
            VehicleSource::Inline(params) => {
                if let Some(n) = &mut params.nonlinear {
                    n.tire_file = io::normalize(&base.join(&n.tire_file))
                        .display()
                        .to_string();
                }
            }
        }
        Ok(())
    }

    /// The vehicle parameters (after [`SimConfig::resolve_vehicle`]).
    pub fn vehicle_params(&self) -> Result<&VehicleParams> {
        match &self.vehicle {
            VehicleSource::Inline(p) => Ok(p),
            VehicleSource::Path(p) => {
                Err(Error::Invalid(format!("vehicle file {p} was not resolved")))
            }
        }
    }

    /// Check every field; `place` is the file name for messages.
    pub fn validate(&self, place: &str) -> Result<()> {
        let field = |name: &str, msg: String| Error::field(format!("{place}: field {name}"), msg);
        // One run is held in memory (≈ 60 columns of f64): at most 10⁸ samples.
        crate::error::check_positive(place, "duration_s", self.duration_s, 3600.0)?;
        crate::error::check_positive(place, "sample_rate_hz", self.sample_rate_hz, 100_000.0)?;
        if let Some(scale) = self.noise_scale {
            crate::error::check_real(place, "noise_scale", scale, 0.0, 100.0)?;
        }
        for (name, factor) in &self.noise_channel_scale {
            let key = format!("noise_channel_scale.{name}");
            crate::error::check_real(place, &key, *factor, 0.0, 100.0)?;
            if crate::sensors::NoiseVariances::default()
                .scale_column(name, 1.0)
                .is_none()
            {
                return Err(field(
                    &key,
                    format!(
                        "`{name}` is not a column the sensor chain delivers (the meas_* names of CONVENTIONS.md)"
                    ),
                ));
            }
        }
        if self.duration_s * self.sample_rate_hz > 1e8 {
            return Err(field(
                "duration_s",
                format!(
                    "duration_s × sample_rate_hz is {:.3e} samples; at most 1e8 in one run",
                    self.duration_s * self.sample_rate_hz
                ),
            ));
        }
        match (&self.speed_kmh, &self.speed_profile) {
            (Some(_), Some(_)) => {
                return Err(field(
                    "speed_profile",
                    "give either speed_kmh or speed_profile, not both".into(),
                ));
            }
            (None, None) => {
                return Err(field(
                    "speed_kmh",
                    "a speed (speed_kmh or speed_profile) is required".into(),
                ));
            }
            (Some(v), None) if !(v.is_finite() && *v > 0.0) => {
                return Err(field("speed_kmh", format!("must be positive, got {v}")));
            }
            (None, Some(points)) => {
                if points.is_empty() {
                    return Err(field("speed_profile", "needs at least one point".into()));
                }
                for (i, p) in points.iter().enumerate() {
                    if !(p.speed_kmh.is_finite() && p.speed_kmh > 0.0) {
                        return Err(field(
                            &format!("speed_profile[{i}].speed_kmh"),
                            format!("must be positive, got {}", p.speed_kmh),
                        ));
                    }
                    if !p.t_s.is_finite()
                        || (i == 0 && p.t_s != 0.0)
                        || (i > 0 && p.t_s <= points[i - 1].t_s)
                    {
                        return Err(field(
                            &format!("speed_profile[{i}].t_s"),
                            "times must start at 0 and increase".into(),
                        ));
                    }
                }
            }
            _ => {}
        }
        self.road.validate(&format!("{place}: field road"))?;
        self.sensors
            .validate(&format!("{place}: field sensors"), self.sample_rate_hz)?;
        if let VehicleSource::Inline(p) = &self.vehicle {
            p.validate(&format!("{place}: field vehicle"))?;
        }
        Ok(())
    }

    /// The speed profile as points (a constant speed is one point).
    pub fn speed_points(&self) -> Vec<SpeedPoint> {
        match (&self.speed_profile, self.speed_kmh) {
            (Some(points), _) => points.clone(),
            (None, Some(v)) => vec![SpeedPoint {
                t_s: 0.0,
                speed_kmh: v,
            }],
            (None, None) => vec![],
        }
    }

    /// Number of samples of the run (t = 0 included).
    pub fn samples(&self) -> usize {
        (self.duration_s * self.sample_rate_hz).round() as usize + 1
    }
}

/// The road a config drives over: from a file, or synthesised with the config's seed.
pub fn road_for(config: &SimConfig, road_file: Option<&Path>) -> Result<RoadProfile> {
    let params = config.vehicle_params()?;
    let schedule = SpeedSchedule::new(&config.speed_points());
    let needed = params.wheelbase_m() + schedule.distance_m(config.duration_s);
    match road_file {
        Some(path) => {
            let road = RoadProfile::read_csv(path)?;
            let have = road.x_end_m() - road.x0_m;
            if have + 1e-9 < needed {
                return Err(Error::Invalid(format!(
                    "{}: the road is {have:.3} m long but the run needs {needed:.3} m (wheelbase + distance driven)",
                    path.display()
                )));
            }
            Ok(road)
        }
        None => config.road.synthesize(needed + 1.0, config.seed),
    }
}

/// Simulate a run; returns the table of every signal (CONVENTIONS.md column names).
pub fn simulate(config: &SimConfig, road: &RoadProfile) -> Result<Table> {
    let params = config.vehicle_params()?;
    let schedule = SpeedSchedule::new(&config.speed_points());
    let needed = params.wheelbase_m() + schedule.distance_m(config.duration_s);
    if road.x_end_m() - road.x0_m + 1e-9 < needed {
        return Err(Error::Invalid(format!(
            "the road is {:.3} m long but the run needs {needed:.3} m",
            road.x_end_m() - road.x0_m
        )));
    }
    let input = RoadInput {
        road,
        wheelbase_m: params.wheelbase_m(),
    };
    let dt = 1.0 / config.sample_rate_hz;
    match config.plant {
        PlantKind::Linear => run_plant(config, LinearPlant::new(params, input, schedule)),
        PlantKind::Nonlinear => {
            let tire = tire_of(params)?;
            run_plant(
                config,
                NonlinearPlant::new(params, tire, input, schedule, dt)?,
            )
        }
    }
}

/// The MF 5.2 tyre named by the vehicle's `nonlinear.tire_file`.
pub fn tire_of(params: &VehicleParams) -> Result<Mf52Tire> {
    let n = params.nonlinear.as_ref().ok_or_else(|| {
        Error::Invalid(format!(
            "vehicle `{}` has no `nonlinear` section: the nonlinear plant needs one (or use --plant linear)",
            params.name
        ))
    })?;
    Mf52Tire::from_file(Path::new(&n.tire_file))
}

fn run_plant(config: &SimConfig, mut plant: impl Plant) -> Result<Table> {
    let n = config.samples();
    let dt = 1.0 / config.sample_rate_hz;
    let mut rec = Recorder::with_capacity(n);
    for k in 0..n {
        if k > 0 {
            plant.advance(dt);
        }
        let sample = plant.sample();
        if sample.fz_n.iter().chain(&sample.q).any(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "the simulation diverged at t = {:.3} s",
                k as f64 * dt
            )));
        }
        rec.push(k as f64 * dt, &sample);
    }
    let mut rng = seeds::rng(config.seed, Purpose::SensorNoise, &[]);
    let meas = sensors::measure(
        &rec.truth,
        dt,
        &config.sensors,
        config.noise_variances(),
        &mut rng,
    );
    // The speed signal draws from its own stream: the other signals' noise is unchanged.
    let mut speed_rng = seeds::rng(config.seed, Purpose::SpeedNoise, &[]);
    let speed = sensors::measure_speed(
        &rec.v_mps,
        dt,
        config.noise_variances().speed_m2ps2,
        &mut speed_rng,
    );
    let mut table = rec.into_table(meas);
    table.push("meas_speed_mps", speed);
    Ok(table)
}

/// Collects the true signals sample by sample.
struct Recorder {
    t_s: Vec<f64>,
    x_m: Vec<f64>,
    v_mps: Vec<f64>,
    ax_mps2: Vec<f64>,
    road_m: [Vec<f64>; 4],
    fz_n: [Vec<f64>; 4],
    zs_dot_mps: Vec<f64>,
    roll_rad: Vec<f64>,
    roll_acc_dps2: Vec<f64>,
    pitch_rad: Vec<f64>,
    pitch_acc_dps2: Vec<f64>,
    zu_m: [Vec<f64>; 4],
    truth: TrueSignals,
}

impl Recorder {
    fn with_capacity(n: usize) -> Self {
        let v = || Vec::with_capacity(n);
        Recorder {
            t_s: v(),
            x_m: v(),
            v_mps: v(),
            ax_mps2: v(),
            road_m: std::array::from_fn(|_| v()),
            fz_n: std::array::from_fn(|_| v()),
            zs_dot_mps: v(),
            roll_rad: v(),
            roll_acc_dps2: v(),
            pitch_rad: v(),
            pitch_acc_dps2: v(),
            zu_m: std::array::from_fn(|_| v()),
            truth: TrueSignals {
                zs_m: v(),
                zs_ddot_mps2: v(),
                roll_rate_dps: v(),
                pitch_rate_dps: v(),
                zu_ddot_mps2: std::array::from_fn(|_| v()),
            },
        }
    }

    fn push(&mut self, t: f64, s: &PlantSample) {
        self.t_s.push(t);
        self.x_m.push(s.x_m);
        self.v_mps.push(s.v_mps);
        self.ax_mps2.push(s.ax_mps2);
        for w in Wheel::ALL {
            let i = w.index();
            self.road_m[i].push(s.road_m[i]);
            self.fz_n[i].push(s.fz_n[i]);
            self.zu_m[i].push(s.q[zu_index(w)]);
            self.truth.zu_ddot_mps2[i].push(s.qdd[zu_index(w)]);
        }
        self.truth.zs_m.push(s.q[ZS]);
        self.zs_dot_mps.push(s.qd[ZS]);
        self.truth.zs_ddot_mps2.push(s.qdd[ZS]);
        self.roll_rad.push(s.q[ROLL]);
        self.truth
            .roll_rate_dps
            .push(units::deg_from_rad(s.qd[ROLL]));
        self.roll_acc_dps2.push(units::deg_from_rad(s.qdd[ROLL]));
        self.pitch_rad.push(s.q[PITCH]);
        self.truth
            .pitch_rate_dps
            .push(units::deg_from_rad(s.qd[PITCH]));
        self.pitch_acc_dps2.push(units::deg_from_rad(s.qdd[PITCH]));
    }

    fn into_table(self, meas: sensors::Measurements) -> Table {
        let mut t = Table::new();
        t.push("t_s", self.t_s);
        t.push("x_m", self.x_m);
        t.push("v_mps", self.v_mps);
        t.push("ax_mps2", self.ax_mps2);
        let [r0, r1, r2, r3] = self.road_m;
        for (w, col) in Wheel::ALL.into_iter().zip([r0, r1, r2, r3]) {
            t.push(wheel_column("road", w, "m"), col);
        }
        let [f0, f1, f2, f3] = self.fz_n;
        for (w, col) in Wheel::ALL.into_iter().zip([f0, f1, f2, f3]) {
            t.push(wheel_column("fz", w, "n"), col);
        }
        t.push("zs_m", self.truth.zs_m);
        t.push("zs_dot_mps", self.zs_dot_mps);
        t.push("zs_ddot_mps2", self.truth.zs_ddot_mps2);
        t.push("roll_rad", self.roll_rad);
        t.push("roll_rate_dps", self.truth.roll_rate_dps);
        t.push("roll_acc_dps2", self.roll_acc_dps2);
        t.push("pitch_rad", self.pitch_rad);
        t.push("pitch_rate_dps", self.truth.pitch_rate_dps);
        t.push("pitch_acc_dps2", self.pitch_acc_dps2);
        let [z0, z1, z2, z3] = self.zu_m;
        for (w, col) in Wheel::ALL.into_iter().zip([z0, z1, z2, z3]) {
            t.push(wheel_column("zu", w, "m"), col);
        }
        let [a0, a1, a2, a3] = self.truth.zu_ddot_mps2;
        for (w, col) in Wheel::ALL.into_iter().zip([a0, a1, a2, a3]) {
            t.push(wheel_column("zu_ddot", w, "mps2"), col);
        }
        t.push("meas_zs_m", meas.zs_m);
        t.push("meas_zs_dot_mps", meas.zs_dot_mps);
        t.push("meas_zs_ddot_mps2", meas.zs_ddot_mps2);
        t.push("meas_roll_rate_dps", meas.roll_rate_dps);
        t.push("meas_roll_acc_dps2", meas.roll_acc_dps2);
        t.push("meas_pitch_rate_dps", meas.pitch_rate_dps);
        t.push("meas_pitch_acc_dps2", meas.pitch_acc_dps2);
        let [m0, m1, m2, m3] = meas.zu_ddot_mps2;
        for (w, col) in Wheel::ALL.into_iter().zip([m0, m1, m2, m3]) {
            t.push(wheel_column("meas_zu_ddot", w, "mps2"), col);
        }
        t
    }
}

/// The JSON beside a run CSV: everything needed to make the run again.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSidecar {
    /// roadsense's version.
    pub roadsense_version: String,
    /// Git revision roadsense was built from.
    pub git_revision: String,
    /// Seed of the road and the noise.
    pub seed: u64,
    /// The road file driven over, if one was given (otherwise the road was synthesised
    /// from `config.road` and `seed`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road_file: Option<String>,
    /// Number of samples written.
    pub samples: usize,
    /// The full config, vehicle inline.
    pub config: SimConfig,
}

/// The sidecar path beside a CSV path: `runs/c60.csv` → `runs/c60.json`.
pub fn sidecar_path(csv: &Path) -> PathBuf {
    csv.with_extension("json")
}
