//! A **fusion** of an LSTM and a DKF-UI on the same run: per quantity, a fixed convex
//! combination of the two estimates, `ŷ = w·ŷ_LSTM + (1 − w)·ŷ_DKF-UI`.
//!
//! Why: the two make different errors — the LSTM's come from what its training data and
//! memory cover, the filter's from its linear model's mismatch with the plant (the dampers'
//! asymmetry, the warp prior) — so where neither is much better than the other their
//! average beats both (for errors of equal size and correlation ρ, the average's RMS is
//! √((1 + ρ)/2) of either). The weights are chosen on selection seeds, per quantity (the
//! LSTM's force with wheel accelerometers is three times the filter's accuracy; their road
//! estimates are close). Extra columns (payload estimates) are kept from both members.

use super::dkf_ui::{DkfUi, DkfUiConfig};
use super::lstm::{LstmMode, LstmRunner};
use super::{Estimates, Estimator};
use crate::error::{Error, Result};
use crate::io::Table;
use crate::wheel::PerWheel;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A fusion config (`configs/fusion/*.json`; paths relative to the file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionConfig {
    /// The LSTM checkpoint folder.
    pub checkpoint: String,
    /// The LSTM's inference mode: `streaming` (default) or `window`.
    #[serde(default = "streaming")]
    pub mode: String,
    /// The DKF-UI config; default the compiled-in default (`configs/dkfui/default.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dkf_ui: Option<String>,
    /// The LSTM's weight for the forces, in [0, 1] (the DKF-UI's is 1 − it).
    pub lstm_weight_force: f64,
    /// The LSTM's force weight (where a speed expert's gate is shut) once the body
    /// accelerometer's measured noise floor reaches noise case 1's variance, blended linearly
    /// from `lstm_weight_force` at a clean floor: the DKF-UI member's force error grows with
    /// the sensors' noise faster than a noise-augmented LSTM's (the `wheels` LSTM: +26 % from
    /// no noise to case 2, the default DKF-UI +110 %), so the better mix moves toward the LSTM
    /// as the sensors get noisier. The floor is the payload's ([`super::payload::NoiseMeter`]:
    /// the running mean of the squared second difference over 6, causal, O(1) per sample),
    /// read from `meas_zs_ddot_mps2`. Default: `lstm_weight_force` at every noise level.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lstm_weight_force_noisy: Option<f64>,
    /// The LSTM's weight for the road heights, in [0, 1].
    pub lstm_weight_road: f64,
    /// Add the longitudinal load transfer from the measured speed `meas_speed_mps` to the
    /// LSTM's forces ([`super::dkf_ui::LoadTransfer`], with the DKF-UI member's
    /// car): an LSTM trained at constant speed has never seen it; default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub load_transfer: bool,
    /// The payload option for both members: the sprung mass tracked online from the measured
    /// heave balance and its static load carried in the forces (the LSTMs' `--payload`, the
    /// DKF-UI's `estimate_payload`; one estimate, the same in both); default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub payload: bool,
    /// With `payload`, the DKF-UI member's `payload_sag_threshold_kg`: the static sag it takes
    /// off the measured body height is that of the payload's departure shrunk by a second
    /// garrote of this threshold (kg); its forces and the LSTM's keep the estimate itself.
    /// Default none (the sag of the estimate).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload_sag_threshold_kg: Option<f64>,
    /// A second estimator for changing speeds that takes over the LSTM's share where the car
    /// is away from the first one's training speed or accelerating ([`SpeedGate`]): an LSTM
    /// trained over changing speeds (`checkpoints/wheels-speed`) or a wheelbase read-out
    /// (`checkpoints/paper-speed`, a folder `roadsense fit` wrote); default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_expert: Option<SpeedExpertConfig>,
    /// Below this measured speed (km/h; over a 5 km/h ramp, from `meas_speed_mps` low-passed
    /// at the DKF-UI member's corner) the forces are the DKF-UI's alone: no LSTM was trained
    /// there (`wheels` at 60 km/h, the speed expert from 30 km/h up); the roads keep their
    /// weights.
    /// Default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dkf_force_below_kmh: Option<f64>,
    /// How the weights were chosen (free text, for the reader).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub chosen: String,
}

/// The speed expert of a fusion config and its gate (speeds in km/h, accelerations in m/s²).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedExpertConfig {
    /// The expert's folder (relative to the fusion config): an LSTM checkpoint, or a
    /// wheelbase read-out (recognised by its `model.json`).
    pub checkpoint: String,
    /// The speed the first LSTM was trained at; default 60.
    #[serde(default = "sixty")]
    pub training_speed_kmh: f64,
    /// |v − training speed| below which the first LSTM keeps its share; default 1.
    #[serde(default = "one")]
    pub speed_deadband_kmh: f64,
    /// Beyond the dead band, the speed difference over which the expert takes over; default 3.
    #[serde(default = "three")]
    pub speed_ramp_kmh: f64,
    /// |a_x| below which the first LSTM keeps its share (above the speed signal's noise after
    /// the load transfer's low-pass); default 0.3.
    #[serde(default = "point_three")]
    pub accel_deadband_mps2: f64,
    /// Beyond the dead band, the acceleration over which the expert takes over; default 0.5.
    #[serde(default = "point_five")]
    pub accel_ramp_mps2: f64,
    /// Time constant of the gate's release (it opens at once and closes with this decay, as
    /// the body settles after a change of speed), s; default 0.5.
    #[serde(default = "point_five")]
    pub hold_s: f64,
    /// The lowest speed of the expert's training data: below it (over a 5 km/h ramp) the
    /// expert would extrapolate and the first LSTM keeps its share; default 30.
    #[serde(default = "thirty")]
    pub expert_min_speed_kmh: f64,
    /// The LSTM share's force weight where the gate is open (the fusion's `lstm_weight_force`
    /// where it is shut, blended by the gate's weight between): away from its training
    /// speed the DKF-UI member may deserve more of the force than at it. Default: the fusion's
    /// `lstm_weight_force` everywhere.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lstm_weight_force_open: Option<f64>,
}

fn thirty() -> f64 {
    30.0
}

fn sixty() -> f64 {
    60.0
}
fn one() -> f64 {
    1.0
}
fn three() -> f64 {
    3.0
}
fn point_three() -> f64 {
    0.3
}
fn point_five() -> f64 {
    0.5
}

/// The gate of a speed expert: its weight at every sample, from the measured speed
/// `meas_speed_mps` low-passed (the load transfer's corner) and its derivative — 0 at the
/// first LSTM's training speed and at constant speed, 1 away from it or while accelerating.
/// Causal: the weight at sample k uses samples up to k.
#[derive(Debug, Clone)]
pub struct SpeedGate {
    pub config: SpeedExpertConfig,
    /// Corner of the speed's low-pass, Hz.
    pub lowpass_hz: f64,
}

impl SpeedGate {
    /// The expert's weight at every sample of `run`.
    pub fn weights(&self, run: &Table, source: &str) -> Result<Vec<f64>> {
        let dt = super::sample_time_s(run, source)?;
        let (smooth, ax) = super::smoothed_speed(run, source, self.lowpass_hz, || {
            format!(
                "{source}: a fusion with a speed expert needs the column meas_speed_mps (the car's measured speed)"
            )
        })?;
        let c = &self.config;
        let ramp = |x: f64, dead: f64, width: f64| ((x - dead) / width).clamp(0.0, 1.0);
        let release = (-dt / c.hold_s).exp();
        let mut held = 0.0f64;
        Ok(smooth
            .iter()
            .zip(&ax)
            .map(|(v, a)| {
                let kmh = v * 3.6;
                let off = (kmh - c.training_speed_kmh).abs();
                let g = ramp(off, c.speed_deadband_kmh, c.speed_ramp_kmh).max(ramp(
                    a.abs(),
                    c.accel_deadband_mps2,
                    c.accel_ramp_mps2,
                ));
                held = g.max(held * release);
                held * ramp(kmh, c.expert_min_speed_kmh - 5.0, 5.0)
            })
            .collect())
    }
}

/// The two members and the LSTM's weight for the forces and for the roads (in [0, 1]); with
/// a speed expert, the LSTM's share is the gated mix of the LSTM and the expert. With both
/// weights 1 and no `dkf_force_below_kmh` the DKF-UI has no share and is not run (a sensor
/// set without the wheel accelerometers it needs: `configs/fusion/paper.json`).
pub struct Fusion {
    pub lstm: LstmRunner,
    pub dkf: DkfUi,
    pub lstm_weight_force: f64,
    /// [`FusionConfig::lstm_weight_force_noisy`].
    pub lstm_weight_force_noisy: Option<f64>,
    pub lstm_weight_road: f64,
    pub speed_expert: Option<(Box<dyn Estimator + Send>, SpeedGate)>,
    /// [`FusionConfig::dkf_force_below_kmh`].
    pub dkf_force_below_kmh: Option<f64>,
}

fn streaming() -> String {
    "streaming".into()
}

impl FusionConfig {
    /// The weights in [0, 1], the mode, the DKF-UI's speed limit in [5, 300] km/h; returns the
    /// LSTM mode.
    fn check(&self, place: &str) -> Result<LstmMode> {
        for (name, w) in [
            ("lstm_weight_force", self.lstm_weight_force),
            ("lstm_weight_road", self.lstm_weight_road),
            (
                "lstm_weight_force_noisy",
                self.lstm_weight_force_noisy.unwrap_or(0.0),
            ),
            (
                "speed_expert.lstm_weight_force_open",
                self.speed_expert
                    .as_ref()
                    .and_then(|e| e.lstm_weight_force_open)
                    .unwrap_or(0.0),
            ),
        ] {
            if !(0.0..=1.0).contains(&w) {
                return Err(Error::field(
                    format!("{place}: field {name}"),
                    format!("must lie in [0, 1], got {w}"),
                ));
            }
        }
        if let Some(v) = self.dkf_force_below_kmh
            && !(v.is_finite() && (5.0..=300.0).contains(&v))
        {
            return Err(Error::field(
                format!("{place}: field dkf_force_below_kmh"),
                format!("must lie in [5, 300] km/h, got {v}"),
            ));
        }
        // Its range is the DKF-UI member's (checked where the member takes it, in `load`).
        if self.payload_sag_threshold_kg.is_some() && !self.payload {
            return Err(Error::field(
                format!("{place}: field payload_sag_threshold_kg"),
                "applies only with \"payload\": true",
            ));
        }
        match self.mode.as_str() {
            "streaming" => Ok(LstmMode::Streaming),
            "window" => Ok(LstmMode::Window),
            m => Err(Error::field(
                format!("{place}: field mode"),
                format!("must be streaming or window, got `{m}`"),
            )),
        }
    }
}

/// The speed expert (an LSTM or a wheelbase read-out, from `e.checkpoint` beside the config
/// in `dir`) and its gate, its fields checked against their ranges.
fn speed_expert(
    e: &SpeedExpertConfig,
    c: &FusionConfig,
    place: &str,
    dir: &Path,
    mode: LstmMode,
    vehicle: &crate::vehicle::VehicleParams,
    config: &DkfUiConfig,
) -> Result<(Box<dyn Estimator + Send>, SpeedGate)> {
    for (name, v, lo, hi) in [
        ("training_speed_kmh", e.training_speed_kmh, 1.0, 300.0),
        ("speed_deadband_kmh", e.speed_deadband_kmh, 0.0, 100.0),
        ("speed_ramp_kmh", e.speed_ramp_kmh, 1e-3, 100.0),
        ("accel_deadband_mps2", e.accel_deadband_mps2, 0.0, 20.0),
        ("accel_ramp_mps2", e.accel_ramp_mps2, 1e-3, 20.0),
        ("hold_s", e.hold_s, 1e-3, 60.0),
        ("expert_min_speed_kmh", e.expert_min_speed_kmh, 0.0, 300.0),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(Error::field(
                format!("{place}: field speed_expert.{name}"),
                format!("must lie in [{lo}, {hi}], got {v}"),
            ));
        }
    }
    let folder = crate::io::normalize(&dir.join(&e.checkpoint));
    let expert: Box<dyn Estimator + Send> = if folder.join(super::wheelbase::MODEL_FILE).exists() {
        if c.payload {
            return Err(Error::field(
                format!("{place}: field payload"),
                "the payload option needs LSTM members; the speed expert is a wheelbase read-out",
            ));
        }
        Box::new(super::wheelbase::WheelbaseReadout::load(&folder)?)
    } else {
        let mut runner = LstmRunner::load(&folder, crate::train::Backend::Flex, mode)?;
        if c.payload {
            runner.enable_payload(vehicle.clone())?;
        }
        Box::new(runner)
    };
    let gate = SpeedGate {
        config: e.clone(),
        lowpass_hz: config.load_transfer_lowpass_hz,
    };
    Ok((expert, gate))
}

impl Fusion {
    /// Read and validate a fusion config and load its two members.
    pub fn load(path: &Path) -> Result<Fusion> {
        let c: FusionConfig = crate::io::read_json(path)?;
        let place = path.display().to_string();
        let mode = c.check(&place)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut lstm = LstmRunner::load(
            &crate::io::normalize(&dir.join(&c.checkpoint)),
            crate::train::Backend::Flex,
            mode,
        )?;
        let (mut config, vehicle) = match &c.dkf_ui {
            Some(rel) => DkfUiConfig::load(&crate::io::normalize(&dir.join(rel)))?,
            None => (
                DkfUiConfig::strongest(),
                crate::vehicle::VehicleParams::paper_sedan(),
            ),
        };
        if c.payload {
            lstm.enable_payload(vehicle.clone())?;
            config.estimate_payload = true;
            if c.payload_sag_threshold_kg.is_some() {
                config.payload_sag_threshold_kg = c.payload_sag_threshold_kg;
                config.validate(&place)?;
            }
        }
        let speed_expert = match &c.speed_expert {
            None => None,
            Some(e) => Some(speed_expert(e, &c, &place, dir, mode, &vehicle, &config)?),
        };
        if c.load_transfer {
            // The DKF-UI member's car and low-pass, quasi-static whatever the member's own
            // form (see `LoadTransfer::with_default_lowpass`).
            lstm.load_transfer = Some(super::dkf_ui::LoadTransfer::quasi_static(
                vehicle.clone(),
                config.load_transfer_lowpass_hz,
            ));
        }
        Ok(Fusion {
            lstm,
            dkf: DkfUi {
                config,
                vehicle,
                noise: crate::sensors::NoiseCase::None,
                plant_is_linear: false,
            },
            lstm_weight_force: c.lstm_weight_force,
            lstm_weight_force_noisy: c.lstm_weight_force_noisy,
            lstm_weight_road: c.lstm_weight_road,
            speed_expert,
            dkf_force_below_kmh: c.dkf_force_below_kmh,
        })
    }

    /// The LSTM member's estimates: the first LSTM's, or with a speed expert the per-sample
    /// mix `(1 − g)·first + g·expert` of forces and roads by the gate's weight g (the extra
    /// columns are the first LSTM's); and the gate's weights, with a speed expert.
    fn lstm_estimate(
        &mut self,
        run: &Table,
        source: &str,
    ) -> Result<(Estimates, Option<Vec<f64>>)> {
        let mut a = self.lstm.estimate(run, source)?;
        let mut gate_weights = None;
        if let Some((expert, gate)) = &mut self.speed_expert {
            let b = expert.estimate(run, source)?;
            let g = gate.weights(run, source)?;
            for w in crate::wheel::Wheel::ALL {
                for (series, other) in [
                    (&mut a.fz_n[w], &b.fz_n[w]),
                    (&mut a.road_m[w], &b.road_m[w]),
                ] {
                    for ((x, y), gk) in series.iter_mut().zip(other).zip(&g) {
                        *x = (1.0 - gk) * *x + gk * y;
                    }
                }
            }
            gate_weights = Some(g);
        }
        Ok((a, gate_weights))
    }

    /// Has the DKF-UI a share anywhere (else it is not run)?
    pub fn runs_dkf_ui(&self) -> bool {
        self.lstm_weight_force < 1.0
            || self.lstm_weight_road < 1.0
            || self.dkf_force_below_kmh.is_some()
            || self
                .speed_expert
                .as_ref()
                .is_some_and(|(_, g)| g.config.lstm_weight_force_open.is_some_and(|w| w < 1.0))
    }

    /// The LSTM's force weight at each sample of `run`: `lstm_weight_force` (toward
    /// `lstm_weight_force_noisy` as the measured noise floor rises to case 1's), blended
    /// toward the speed expert's `lstm_weight_force_open` by the gate's weights `gate` where
    /// it has one, going to 0 below `dkf_force_below_kmh` of the measured speed (over 5 km/h).
    fn force_weights(&self, run: &Table, source: &str, gate: Option<&[f64]>) -> Result<Vec<f64>> {
        let shut: Vec<f64> = match self.lstm_weight_force_noisy {
            None => vec![self.lstm_weight_force; run.rows()],
            Some(noisy) => {
                let acc = run.get("meas_zs_ddot_mps2").ok_or_else(|| {
                    Error::Invalid(format!(
                        "{source}: a fusion with lstm_weight_force_noisy needs the column \
                         meas_zs_ddot_mps2 (the body accelerometer, whose noise floor it reads)"
                    ))
                })?;
                let mut meter = super::payload::NoiseMeter::default();
                acc.iter()
                    .map(|&a| {
                        let t = meter.push(a).clamp(0.0, 1.0);
                        (1.0 - t) * self.lstm_weight_force + t * noisy
                    })
                    .collect()
            }
        };
        let open = self
            .speed_expert
            .as_ref()
            .and_then(|(_, g)| g.config.lstm_weight_force_open);
        let base: Vec<f64> = match (gate, open) {
            (Some(g), Some(open)) => g
                .iter()
                .zip(&shut)
                .map(|(gk, s)| (1.0 - gk) * s + gk * open)
                .collect(),
            _ => shut,
        };
        let Some(below) = self.dkf_force_below_kmh else {
            return Ok(base);
        };
        let (smooth, _) = super::smoothed_speed(
            run,
            source,
            self.dkf.config.load_transfer_lowpass_hz,
            || {
                format!(
                    "{source}: a fusion with dkf_force_below_kmh needs the column meas_speed_mps (the car's measured speed)"
                )
            },
        )?;
        Ok(smooth
            .iter()
            .zip(&base)
            .map(|(v, w)| w * ((v * 3.6 - (below - 5.0)) / 5.0).clamp(0.0, 1.0))
            .collect())
    }

    /// The convex combination of two estimates of one run, member by member, with the LSTM's
    /// force weight per sample.
    pub fn combine(&self, lstm: Estimates, dkf: Estimates, force_weights: &[f64]) -> Estimates {
        let mix = |a: &[f64], b: &[f64], w: &dyn Fn(usize) -> f64| -> Vec<f64> {
            a.iter()
                .zip(b)
                .enumerate()
                .map(|(k, (x, y))| w(k) * x + (1.0 - w(k)) * y)
                .collect()
        };
        let mut extra = lstm.extra;
        extra.extend(
            dkf.extra
                .into_iter()
                .map(|(name, v)| (name.replacen("est_", "est_dkf_", 1), v)),
        );
        Estimates {
            fz_n: PerWheel::from_fn(|w| mix(&lstm.fz_n[w], &dkf.fz_n[w], &|k| force_weights[k])),
            road_m: PerWheel::from_fn(|w| {
                mix(&lstm.road_m[w], &dkf.road_m[w], &|_| self.lstm_weight_road)
            }),
            extra,
        }
    }
}

impl Estimator for Fusion {
    fn label(&self) -> String {
        let expert = match &self.speed_expert {
            Some((e, _)) => format!(", {} away from its speed", e.label()),
            None => String::new(),
        };
        if !self.runs_dkf_ui() {
            return format!("{}{expert}", self.lstm.label());
        }
        let open = match &self.speed_expert {
            Some((_, g)) => g
                .config
                .lstm_weight_force_open
                .map(|w| format!(", {w} off its speed"))
                .unwrap_or_default(),
            None => String::new(),
        };
        let noisy = self
            .lstm_weight_force_noisy
            .map(|w| format!(" ({w} noisy)"))
            .unwrap_or_default();
        format!(
            "fusion of {}{expert} ({}{noisy} force{open}, {} road) and {}",
            self.lstm.label(),
            self.lstm_weight_force,
            self.lstm_weight_road,
            self.dkf.label()
        )
    }

    fn estimate(&mut self, run: &Table, source: &str) -> Result<Estimates> {
        let (a, gate) = self.lstm_estimate(run, source)?;
        if !self.runs_dkf_ui() {
            return Ok(a);
        }
        let b = self.dkf.estimate(run, source)?;
        let weights = self.force_weights(run, source, gate.as_deref())?;
        Ok(self.combine(a, b, &weights))
    }
}
