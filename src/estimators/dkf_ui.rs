//! DKF-UI: the paper's discrete Kalman filter with unknown-input estimation (Section III-A,
//! Eqs. 14–19, Tables 3–4), built on the recursive filter of Gillijns & De Moor,
//! "Unbiased minimum-variance input and state estimation for linear discrete-time systems
//! with direct feedthrough", Automatica 43 (2007) 934–937.
//!
//! Model: the linear 7-DOF car of [`crate::vehicle::LinearFullCar`] — the paper's Table 2
//! car (`"model": "table2"`) or the plant's own linearisation (`"model": "linearised"`,
//! [`crate::vehicle::linearise`]: anti-roll bars, `.tir` tyre stiffness and damping,
//! effective damper rates) — road heights as the unknown input `d`, discretised exactly
//! (ZOH or FOH). With tyre damping the wheel accelerations also see the road's rate; the
//! filter takes it as `(d_k − d̂_{k−1})/T`, the previous input estimate a known input. Measurements (paper Table 3) are
//! `y = C x + H d + v`; the accelerations depend on the road through the tyre stiffness,
//! so H has full column rank.
//!
//! Numerics, in a projected square-root form that never inverts an ill-conditioned
//! matrix (with the paper's R = 1e-28·I the innovation covariance of the textbook form
//! reaches a condition number near 1e20):
//! 1. whiten the measurements with R^(-1/2) and split them by an orthogonal transform into
//!    `z1` (which sees the input, `z1 = C1 x + T d + e1`, T 4×4 triangular) and `z2` (which
//!    does not, `z2 = C2 x + e2`), with e1, e2 independent and of unit covariance;
//! 2. update the state with `z2` by Potter's square-root scalar updates (each divides only
//!    by a scalar ≥ 1);
//! 3. estimate the input from `z1` and the updated state, `d̂ = T⁻¹(z1 − C1 x̂)`;
//! 4. propagate the covariance square root: the Cholesky factor of
//!    `(ĀS)(ĀS)ᵀ + B̄B̄ᵀ + Q` with `Ā = Φ − G T⁻¹C1`, `B̄ = −G T⁻¹` (a QR factorisation of
//!    `[ĀS | B̄ | Q^½]ᵀ` should rounding ever defeat it);
//! 5. once the gain has settled — or from the first step with `"covariance":
//!    "steady-state"`, the Riccati equation solved by doubling — keep the gain and skip the
//!    covariance (the system is time-invariant).
//!
//! When H has full column rank this gives the same estimates as the recursion of Gillijns
//! & De Moor (a test checks it against a textbook implementation).
//!
//! What cannot be seen: roll, pitch and warp offsets of the road with the wheels following
//! produce no output (invariant zeros at s = 0), so the road estimate drifts at low
//! frequency and depends on the initial state; reports give band-limited road errors.

use super::warp_preview::{WarpPreview, warp_signs};
use super::{Estimates, Estimator, sample_time_s};
use crate::error::{Error, Result};
use crate::io::Table;
use crate::sensors::NoiseCase;
use crate::units;
use crate::vehicle::VehicleParams;
use crate::vehicle::linear::{
    Hold, LinearFullCar, NQ, NX, PITCH, ROLL, ZS, corner_height, zu_index,
};
use crate::wheel::{PerWheel, Wheel, wheel_column};
use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// How the filter turns states and road estimates into normal forces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ForceFormula {
    /// Static share + k_t·(ẑ_r − ẑ_u): what the plant's tyre carries (the default).
    #[default]
    Consistent,
    /// The paper's Eqs. 30–33 as printed: m_u g + c_s(ẑ_c − ẑ_u) + k_s(ẑ_c − ẑ_u) − k_t(ẑ_u − ẑ_r) + N.
    PaperPrinted,
    /// Newton on the wheel: static share + m_u·z̈_u (the wheel accelerometer as measured) +
    /// the suspension force of the estimated state. Does not rely on the tyre model, so tyre
    /// damping and tyre nonlinearity do not bias it. Needs the wheel accelerometers.
    WheelBalance,
}

/// How the longitudinal load transfer (`load_transfer`) enters the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LoadTransferModel {
    /// `∓ m a_x h / (2 l)` added to the estimated forces (the default): the filter itself
    /// does not know the car accelerates, and the pitch the transfer causes is taken for road.
    #[default]
    QuasiStatic,
    /// The pitch moment `−h·m·a_x` the plant applies to the body, a known input of the
    /// filter's model ([`PitchMomentResponse`]): the body's pitch and the suspension's
    /// travel it causes are the model's own response, so the road estimate does not take
    /// them and the forces carry the transfer with the suspension's dynamics.
    PitchMoment,
}

fn is_quasi_static(m: &LoadTransferModel) -> bool {
    *m == LoadTransferModel::QuasiStatic
}

/// The filter's initial state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum InitialState {
    /// All zero (the paper's Table 4).
    #[default]
    Zero,
    /// The run's own first sample (positions, body rates and road heights; the run starts
    /// settled, so wheel rates are zero): consistent with the run.
    FromRun,
}

/// How the filter's covariance evolves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CovarianceMode {
    /// From P0 by the square-root recursion until the gain settles, then the settled gain
    /// (and again after each re-whitening with R from the data).
    #[default]
    Recursive,
    /// The steady state from the first step: the prior covariance is the stabilising
    /// solution of the filter's Riccati equation (structure-preserving doubling, solved
    /// again at each re-whitening), P0 unused. The same filter once the recursive one has
    /// settled; without its start-up transient.
    SteadyState,
}

/// Measurement-noise covariance R.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum NoiseSpec {
    /// R = r·I in SI units squared (the paper: 1e-28).
    Scalar(f64),
    /// `"from-noise"`: each measurement's variance from the run's noise case (its sidecar),
    /// converted to SI, floored at `r_floor_si`. `"from-data"`: estimated online from the
    /// measurements themselves (no sidecar needed): the running mean of the squared second
    /// difference over 6 (the variance of white noise; a sensor's signal at 1 kHz has almost
    /// none there), floored at `r_floor_si`; the filter is re-whitened when an estimate (after
    /// 50, 100, 200, … samples, then once a second) has moved by more than 5 %.
    Named(String),
}

fn is_recursive(m: &CovarianceMode) -> bool {
    *m == CovarianceMode::Recursive
}

fn default_p0() -> f64 {
    1.0
}
fn default_q() -> f64 {
    1e-14
}
fn default_q_road() -> f64 {
    1e-10
}
fn default_r() -> NoiseSpec {
    NoiseSpec::Scalar(1e-28)
}
fn default_r_floor() -> f64 {
    1e-10
}
fn default_hold() -> HoldName {
    HoldName::Zoh
}

/// The linear car the filter models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ModelName {
    /// The paper's Table 2 car (no anti-roll bars, no tyre damping).
    #[default]
    Table2,
    /// The vehicle file's own linearisation (`vehicle::linearise`).
    Linearised,
}

/// Hold of the road input between samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HoldName {
    Zoh,
    Foh,
}

/// The paper's Table 3 measurements.
pub fn paper_measurements() -> Vec<String> {
    let mut m: Vec<String> = [
        "meas_zs_m",
        "meas_zs_ddot_mps2",
        "meas_roll_acc_dps2",
        "meas_pitch_acc_dps2",
    ]
    .map(String::from)
    .to_vec();
    m.extend(Wheel::ALL.map(|w| wheel_column("meas_zu_ddot", w, "mps2")));
    m
}

/// A DKF-UI config (`configs/dkfui/*.json`). Covariances are in SI units squared of the
/// state or measurement they belong to (m², rad², (m/s)², …), as the paper's Table 4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DkfUiConfig {
    /// The linear car: `table2` (the paper) or `linearised` (the plant's own); default
    /// table2.
    #[serde(default)]
    pub model: ModelName,
    /// Exact discretisation: `zoh` (the paper) or `foh`; default zoh.
    #[serde(default = "default_hold")]
    pub hold: HoldName,
    /// Initial state: `zero` (Table 4) or `from-run`; default zero.
    #[serde(default)]
    pub x0: InitialState,
    /// P0 = p0·I, SI²; default 1 (Table 4).
    #[serde(default = "default_p0")]
    pub p0_si: f64,
    /// `recursive` (default: from P0) or `steady-state` (the Riccati equation's solution
    /// from the first step, [`CovarianceMode`]).
    #[serde(default, skip_serializing_if = "is_recursive")]
    pub covariance: CovarianceMode,
    /// Process noise on the displacement states (z_s, φ, θ, z_u), SI² per step; default 1e-14.
    #[serde(default = "default_q")]
    pub q_displacement_si: f64,
    /// Process noise on the rate states, SI² per step; default 1e-14.
    #[serde(default = "default_q")]
    pub q_rate_si: f64,
    /// Process noise on the previous road input when it is a state (a model with tyre
    /// damping, [`FilterSystem::PreviousInput`]), m² per step; it is copied exactly, so this
    /// only keeps the covariance positive; default 1e-10.
    #[serde(default = "default_q_road")]
    pub q_road_si: f64,
    /// Measurement noise: a number (R = r·I, SI²) or `"from-noise"`; default 1e-28 (Table 4).
    #[serde(default = "default_r")]
    pub r_si: NoiseSpec,
    /// Floor of the variances taken from the noise case, SI²; default 1e-10.
    #[serde(default = "default_r_floor")]
    pub r_floor_si: f64,
    /// Normal-force formula; default consistent.
    #[serde(default)]
    pub force_formula: ForceFormula,
    /// Measurement columns; default the paper's Table 3. A name without the `meas_` prefix
    /// takes the run's true signal (an ideal sensor).
    #[serde(default = "paper_measurements")]
    pub measurements: Vec<String>,
    /// Prior on the suspension's warp travel `δ_lf − δ_lr − δ_rf + δ_rr` (m, standard
    /// deviation per sample), a zero pseudo-measurement each step: the warp is invisible to
    /// the sensors at low frequency (module docs), so without a prior the estimate drifts
    /// in it. Absent: no prior (the paper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warp_prior_m: Option<f64>,
    /// Order of the backward difference that gives the road's rate at sample k from the
    /// estimated heights, where the model's accelerations see it (tyre damping,
    /// [`FilterSystem::PreviousInput`]): 1, `(d_k − d_{k−1})/T`, the rate half a step back;
    /// 2, `(3d_k − 4d_{k−1} + d_{k−2})/(2T)`, the rate at the sample to second order. The
    /// plant's road is smooth between its samples, so its rate within a step is not constant
    /// as FOH's is, and the accelerometers see it at the sample (`configs/dkfui/README.md`:
    /// 42.1 → 33.0 N nominal on the tuning seeds). Default 2; a model without tyre damping
    /// ignores it.
    #[serde(default = "two")]
    pub road_rate_order: u8,
    /// Give the warp prior the road warp the wheelbase preview implies instead of zero
    /// ([`super::warp_preview`]): the rear wheels meet the front wheels' road `a1 + a2` later,
    /// so the road's warp is the filter's own front cross-level now minus one wheelbase back
    /// (distance from the measured speed `meas_speed_mps`), scaled to the wheels' warp by the
    /// car's static response. Needs `warp_prior_m` (then the prior's standard deviation
    /// around that value); default false (the plain zero prior).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub warp_preview: bool,
    /// In the wheel-balance force, the dampers' own law (bump rate while the suspension
    /// compresses, rebound rate while it extends: the vehicle's `nonlinear.{front,rear}_damper`)
    /// at the estimated travel rate instead of the linear model's effective rate
    /// `(c_bump + c_rebound)/2`; the filter itself stays linear. The law's difference from the
    /// effective rate is passed through a first-order causal high-pass at this corner (Hz):
    /// its rectified mean, which the plant balances by settling on its springs (a state the
    /// linear model does not hold), is taken out; and so is its heave component (the four
    /// wheels' mean), since the body's heave balance is measured and the linear model's
    /// suspension forces keep it: the law moves force between the wheels, not their sum.
    /// Needs `"force_formula": "wheel-balance"`; a
    /// vehicle without asymmetric dampers is unchanged. Absent: the effective rate (default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub asymmetric_dampers_hz: Option<f64>,
    /// Estimate the sprung mass online from the body's heave balance (needs the body and
    /// wheel accelerometers and the gyros, [`super::payload`]) and carry its static load in
    /// the forces; default false (the vehicle's nominal mass).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub estimate_payload: bool,
    /// With `estimate_payload`, the static sag taken off the measured body height is that of
    /// the payload's departure from the nominal mass shrunk once more, by a non-negative
    /// garrote of this threshold (kg); the forces keep the estimate itself. The mass estimate
    /// wanders while it converges in the first second, and the sag's change there is in the
    /// road's band; a second threshold keeps that wander out of the road under sensor noise,
    /// at the cost of part of a real payload's sag (`configs/dkfui/README.md`). Absent: the
    /// sag of the estimate itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload_sag_threshold_kg: Option<f64>,
    /// Add the longitudinal load transfer `∓ m a_x h / (2 l)` (front −, rear +) to the forces,
    /// `a_x` the derivative of the measured speed `meas_speed_mps` (low-passed at
    /// `load_transfer_lowpass_hz`), `h` the vehicle's `nonlinear.longitudinal.cg_height_m`:
    /// the pitch it causes is a pitch offset the sensors cannot tell from the road's; default
    /// false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub load_transfer: bool,
    /// Corner of the 2nd-order Butterworth low-pass on the measured speed before it is
    /// differentiated for the load transfer, Hz (lower: less of the speed signal's noise and
    /// quantisation, more lag behind a change of acceleration); default 1.
    #[serde(default = "one_hz")]
    pub load_transfer_lowpass_hz: f64,
    /// How the load transfer enters: `quasi-static` (added to the forces, the default) or
    /// `pitch-moment` (a known input of the filter's model, [`LoadTransferModel`]). Needs
    /// `"load_transfer": true`.
    #[serde(default, skip_serializing_if = "is_quasi_static")]
    pub load_transfer_model: LoadTransferModel,
    /// With `"load_transfer_model": "pitch-moment"`, the acceleration comes from a Kalman
    /// filter of the measured speed ([`super::SpeedKalman`]) whose jerk has this spectral
    /// density, (m/s³)²/Hz (higher: follows a change of acceleration faster, passes more of the
    /// speed signal's noise); default 10. The quasi-static form keeps the low-pass.
    #[serde(default = "ten")]
    pub load_transfer_jerk_psd: f64,
    /// The car the filter models (a vehicle JSON relative to this config); default the
    /// paper's Table 2 car. Robustness studies perturb the plant, never this model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
}

fn one_hz() -> f64 {
    1.0
}

fn two() -> u8 {
    2
}

fn ten() -> f64 {
    10.0
}

impl Default for DkfUiConfig {
    fn default() -> Self {
        serde_json::from_str("{}").expect("all fields have defaults")
    }
}

impl DkfUiConfig {
    /// The default DKF-UI (`configs/dkfui/default.json`, compiled in): the plant's own
    /// linearisation, FOH, gyro rates, wheel-balance forces and the warp prior — the
    /// strongest preset on the tuning seeds (configs/dkfui/README.md). `infer` without
    /// `--config` and eval entries without `config` use it.
    pub fn strongest() -> DkfUiConfig {
        let config: DkfUiConfig =
            serde_json::from_str(include_str!("../../configs/dkfui/default.json"))
                .expect("the shipped default DKF-UI config parses");
        config
    }

    /// Read and validate a DKF-UI config; returns it with the vehicle it models.
    pub fn load(path: &std::path::Path) -> Result<(DkfUiConfig, VehicleParams)> {
        let config: DkfUiConfig = crate::io::read_json(path)?;
        let place = path.display().to_string();
        config.validate(&place)?;
        let vehicle = match &config.vehicle {
            Some(v) => {
                let vpath = crate::io::normalize(
                    &path.parent().unwrap_or(std::path::Path::new(".")).join(v),
                );
                let mut params: VehicleParams = crate::io::read_json(&vpath)?;
                if let Some(n) = &mut params.nonlinear {
                    let dir = vpath.parent().unwrap_or(std::path::Path::new("."));
                    n.tire_file = crate::io::normalize(&dir.join(&n.tire_file))
                        .display()
                        .to_string();
                }
                params.validate(&vpath.display().to_string())?;
                params
            }
            None => VehicleParams::paper_sedan(),
        };
        Ok((config, vehicle))
    }

    /// Check the fields; `place` names the file.
    pub fn validate(&self, place: &str) -> Result<()> {
        for (name, v) in [
            ("p0_si", self.p0_si),
            ("q_displacement_si", self.q_displacement_si),
            ("q_rate_si", self.q_rate_si),
            ("q_road_si", self.q_road_si),
            ("r_floor_si", self.r_floor_si),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::field(
                    format!("{place}: field {name}"),
                    format!("must be positive, got {v}"),
                ));
            }
        }
        match &self.r_si {
            NoiseSpec::Scalar(r) if !(r.is_finite() && (1e-60..=1e30).contains(r)) => {
                return Err(Error::field(
                    format!("{place}: field r_si"),
                    format!("must be within 1e-60 .. 1e30 (a variance in SI units), got {r}"),
                ));
            }
            NoiseSpec::Named(n) if n != "from-noise" && n != "from-data" => {
                return Err(Error::field(
                    format!("{place}: field r_si"),
                    format!("must be a number, \"from-noise\" or \"from-data\", got \"{n}\""),
                ));
            }
            _ => {}
        }
        if !(1..=2).contains(&self.road_rate_order) {
            return Err(Error::field(
                format!("{place}: field road_rate_order"),
                format!("must be 1 or 2, got {}", self.road_rate_order),
            ));
        }
        let lp = self.load_transfer_lowpass_hz;
        if !(lp.is_finite() && lp > 0.0 && lp <= 100.0) {
            return Err(Error::field(
                format!("{place}: field load_transfer_lowpass_hz"),
                format!("must lie in (0, 100] Hz, got {lp}"),
            ));
        }
        let jerk = self.load_transfer_jerk_psd;
        if !(jerk.is_finite() && jerk > 0.0) {
            return Err(Error::field(
                format!("{place}: field load_transfer_jerk_psd"),
                format!("must be a positive spectral density in (m/s^3)^2/Hz, got {jerk}"),
            ));
        }
        if self.load_transfer_model != LoadTransferModel::QuasiStatic && !self.load_transfer {
            return Err(Error::field(
                format!("{place}: field load_transfer_model"),
                "applies only with \"load_transfer\": true",
            ));
        }
        if let Some(t) = self.payload_sag_threshold_kg {
            if !(t.is_finite() && (0.0..=1000.0).contains(&t)) {
                return Err(Error::field(
                    format!("{place}: field payload_sag_threshold_kg"),
                    format!("must lie in [0, 1000] kg, got {t}"),
                ));
            }
            if !self.estimate_payload {
                return Err(Error::field(
                    format!("{place}: field payload_sag_threshold_kg"),
                    "applies only with \"estimate_payload\": true",
                ));
            }
        }
        if let Some(v) = self.warp_prior_m
            && !(v.is_finite() && v > 0.0)
        {
            return Err(Error::field(
                format!("{place}: field warp_prior_m"),
                format!("must be a positive standard deviation in m, got {v}"),
            ));
        }
        if let Some(hz) = self.asymmetric_dampers_hz {
            if !(hz.is_finite() && hz > 0.0 && hz <= 100.0) {
                return Err(Error::field(
                    format!("{place}: field asymmetric_dampers_hz"),
                    format!("must lie in (0, 100] Hz, got {hz}"),
                ));
            }
            if self.force_formula != ForceFormula::WheelBalance {
                return Err(Error::field(
                    format!("{place}: field asymmetric_dampers_hz"),
                    "applies to the wheel-balance force only; set \"force_formula\": \"wheel-balance\"",
                ));
            }
        }
        if self.warp_preview && self.warp_prior_m.is_none() {
            return Err(Error::field(
                format!("{place}: field warp_preview"),
                "needs warp_prior_m (the prior's standard deviation around the previewed warp)",
            ));
        }
        for m in &self.measurements {
            if measurement_row(m).is_none() {
                return Err(Error::field(
                    format!("{place}: field measurements"),
                    format!("unknown measurement `{m}`"),
                ));
            }
        }
        Ok(())
    }
}

/// What a measurement observes: a state (index) or an acceleration (row of q̈), and the
/// factor that converts its column to SI.
#[derive(Debug, Clone, Copy)]
enum Observed {
    State(usize),
    Acceleration(usize),
}

/// A measurement column: a `meas_*` column (what the sensors deliver, the default) or the
/// run's true signal of the same name without the prefix (an ideal sensor, for studies).
fn measurement_row(name: &str) -> Option<(Observed, f64)> {
    let deg = units::rad_from_deg(1.0);
    let name = name.strip_prefix("meas_").unwrap_or(name);
    let name = &format!("meas_{name}");
    Some(match name.as_str() {
        "meas_zs_m" => (Observed::State(ZS), 1.0),
        "meas_zs_dot_mps" => (Observed::State(NQ + ZS), 1.0),
        "meas_roll_rate_dps" => (Observed::State(NQ + ROLL), deg),
        "meas_pitch_rate_dps" => (Observed::State(NQ + PITCH), deg),
        "meas_zs_ddot_mps2" => (Observed::Acceleration(ZS), 1.0),
        "meas_roll_acc_dps2" => (Observed::Acceleration(ROLL), deg),
        "meas_pitch_acc_dps2" => (Observed::Acceleration(PITCH), deg),
        _ => {
            let w = Wheel::ALL
                .into_iter()
                .find(|w| *name == wheel_column("meas_zu_ddot", *w, "mps2"))?;
            (Observed::Acceleration(zu_index(w)), 1.0)
        }
    })
}

/// Noise variance (SI²) of a measurement under a noise case: the column's variance in its
/// own unit, times the square of its factor to SI ([`measurement_row`]).
fn noise_variance_si(name: &str, case: NoiseCase) -> f64 {
    if !name.starts_with("meas_") {
        return 0.0; // a true signal carries no noise
    }
    let factor = measurement_row(name).map_or(1.0, |(_, f)| f);
    case.variances().of_column(name).unwrap_or(0.0) * (factor * factor)
}

/// A linear discrete system with unknown input and direct feedthrough:
/// `x_{k+1} = A x_k + G d_k + w_k`, `y_k = C x_k + H d_k + v_k`,
/// `w ~ N(0, diag(q))`, `v ~ N(0, diag(r))`.
#[derive(Debug, Clone)]
pub struct UnknownInputSystem<const N: usize = NX> {
    pub a: SMatrix<f64, N, N>,
    pub g: SMatrix<f64, N, 4>,
    pub c: DMatrix<f64>,
    pub h: DMatrix<f64>,
    pub q: SVector<f64, N>,
    pub r: DVector<f64>,
}

/// How closely a steady-state covariance must satisfy the filter's Riccati equation (the
/// residual's largest entry over the solution's) for its gain to be used. The doubling's
/// answers on the nonlinear plant's runs lie at 1e-10–2e-8 (the 22-state filter's); the
/// linear plant's pathological ones, where rounding in the invisible warp's huge part swamps
/// the rest, at 1e-5–1e-4. 1e-8 until 2026-12-24 (night): it refused 36 of the 3816 settles of
/// `configs/eval/unseen.json`, all at 1.0–1.8e-8, so which of those runs fell back to the
/// recursion turned on rounding (reordering the doubling's products moved the payload
/// filter's band-limited road at 40→100 km/h by 4 %; at 1e-7 by 2e-7).
pub const RICCATI_RESIDUAL: f64 = 1e-7;

/// The projected square-root Gillijns–De Moor filter on an [`UnknownInputSystem`].
#[derive(Debug, Clone)]
pub struct SquareRootGdm<const N: usize = NX> {
    w1: DMatrix<f64>,
    w2: DMatrix<f64>,
    c1: SMatrix<f64, 4, N>,
    c2_rows: Vec<SVector<f64, N>>,
    t_inv: SMatrix<f64, 4, 4>,
    a_bar: SMatrix<f64, N, N>,
    b_bar: SMatrix<f64, N, 4>,
    q_sqrt: SMatrix<f64, N, N>,
    q: SMatrix<f64, N, N>,
    b_bar_outer: SMatrix<f64, N, N>,
    g_t_inv: SMatrix<f64, N, 4>,
    /// Prior state estimate and covariance square root (P = S·Sᵀ).
    pub x: SVector<f64, N>,
    pub s: SMatrix<f64, N, N>,
    covariances: bool,
    /// Freeze the gain once the covariance has converged ([`Self::with_steady_state`]).
    steady_state: bool,
    /// The frozen measurement update once the gain has settled ([`Steady`]).
    steady_gain: Option<Steady<N>>,
    /// The prior square root at the last convergence test, and the steps taken.
    last_prior: Option<SMatrix<f64, N, N>>,
    steps: usize,
}

/// The settled filter's measurement update, folded into two maps of the prior state and
/// the measurements: `x̂ = (I − K C2) x⁻ + K W2 y` with the frozen gain
/// `K = P C2ᵀ (C2 P C2ᵀ + I)⁻¹` (whitened z2 = W2 y), and `z1 = W1 y`, so that a step is three
/// matrix–vector products into buffers that are allocated once.
#[derive(Debug, Clone)]
struct Steady<const N: usize> {
    /// K itself (the tests compare it with the recursion's).
    #[cfg_attr(not(test), allow(dead_code))]
    gain: DMatrix<f64>,
    /// `I − K C2`.
    state_map: SMatrix<f64, N, N>,
    /// `K W2` (N × measurements).
    measurement_map: DMatrix<f64>,
    buffer_x: DVector<f64>,
    buffer_z1: DVector<f64>,
}

impl<const N: usize> Steady<N> {
    fn new(gain: DMatrix<f64>, c2_rows: &[SVector<f64, N>], w2: &DMatrix<f64>) -> Self {
        let mut state_map = SMatrix::<f64, N, N>::identity();
        for (j, c) in c2_rows.iter().enumerate() {
            for r in 0..N {
                for col in 0..N {
                    state_map[(r, col)] -= gain[(r, j)] * c[col];
                }
            }
        }
        Steady {
            measurement_map: &gain * w2,
            gain,
            state_map,
            buffer_x: DVector::zeros(N),
            buffer_z1: DVector::zeros(4),
        }
    }
}

/// One step's estimates with their error covariances.
#[derive(Debug, Clone)]
pub struct GdmStep<const N: usize = NX> {
    /// Filtered state x̂_{k|k}.
    pub x: SVector<f64, N>,
    /// Input estimate d̂_k.
    pub d: SVector<f64, 4>,
    /// Covariance of x − x̂_{k|k}.
    pub p_x: SMatrix<f64, N, N>,
    /// Covariance of d − d̂_k.
    pub p_d: SMatrix<f64, 4, 4>,
}

impl<const N: usize> SquareRootGdm<N> {
    /// Set up the filter; fails when the measurements cannot reconstruct the inputs
    /// (H without full column rank).
    pub fn new(sys: &UnknownInputSystem<N>, x0: SVector<f64, N>, p0: f64) -> Result<Self> {
        let p = sys.c.nrows();
        if p < 4 {
            return Err(Error::Invalid(format!(
                "DKF-UI: {p} measurements cannot reconstruct 4 unknown road inputs (need at least 4)"
            )));
        }
        let l_inv = DMatrix::from_diagonal(&sys.r.map(|r| 1.0 / r.sqrt()));
        let h_bar = &l_inv * &sys.h;
        let sv = h_bar.clone().svd(false, false).singular_values;
        let (smax, smin) = (sv.max(), sv.min());
        if !(smin > 1e-10 * smax) {
            let rank = sv.iter().filter(|s| **s > 1e-10 * smax).count();
            return Err(Error::Invalid(format!(
                "DKF-UI: the measurements cannot reconstruct the road inputs: the feedthrough matrix H has rank {rank} < 4 \
                 (each wheel's road must reach a measurement, e.g. its wheel accelerometer meas_zu_ddot_*)"
            )));
        }
        // Full orthogonal basis [U1 U2] with range(U1) = range(H̄): thin QR of [H̄ | I].
        let mut stacked = DMatrix::<f64>::zeros(p, 4 + p);
        stacked.view_mut((0, 0), (p, 4)).copy_from(&h_bar);
        stacked.view_mut((0, 4), (p, p)).fill_with_identity();
        let qr = stacked.qr();
        let u = qr.q();
        let r = qr.r();
        let t = SMatrix::<f64, 4, 4>::from_fn(|i, j| r[(i, j)]);
        // H̄'s rank was checked above, but a whitening of extreme scale (r_si near the
        // float range) can still leave T singular in floating point: an error, not a panic.
        let t_inv = t.try_inverse().ok_or_else(|| {
            Error::Invalid(
                "DKF-UI: the whitened feedthrough matrix is singular in floating point;                  the measurement noise r_si is too extreme (use values within 1e-30 .. 1e30)"
                    .into(),
            )
        })?;
        let w1 = u.columns(0, 4).transpose() * &l_inv;
        let w2 = u.columns(4, p - 4).transpose() * &l_inv;
        let c1 = &w1 * &sys.c;
        let c2 = &w2 * &sys.c;
        let c1s = SMatrix::<f64, 4, N>::from_fn(|i, j| c1[(i, j)]);
        let c2_rows = (0..c2.nrows())
            .map(|j| SVector::<f64, N>::from_fn(|i, _| c2[(j, i)]))
            .collect();
        let g_t_inv = sys.g * t_inv;
        Ok(SquareRootGdm {
            a_bar: sys.a - g_t_inv * c1s,
            b_bar: -g_t_inv,
            b_bar_outer: g_t_inv * g_t_inv.transpose(),
            q: SMatrix::from_diagonal(&sys.q),
            q_sqrt: SMatrix::from_diagonal(&sys.q.map(f64::sqrt)),
            g_t_inv,
            w1,
            w2,
            c1: c1s,
            c2_rows,
            t_inv,
            x: x0,
            s: SMatrix::<f64, N, N>::identity() * p0.sqrt(),
            covariances: true,
            steady_state: false,
            steady_gain: None,
            last_prior: None,
            steps: 0,
        })
    }

    /// Once the covariance has converged (its prior square root changes by less than 5e-5
    /// of itself over 50 steps) keep the gain it gives — the system is time-invariant, so this is
    /// the same filter — and skip the covariance's propagation from then on.
    pub fn with_steady_state(mut self) -> Self {
        self.steady_state = true;
        self
    }

    /// Number of measurements the filter takes.
    pub fn measurements(&self) -> usize {
        self.w1.ncols()
    }

    /// Jump to the steady state: the prior covariance becomes the stabilising solution P of
    /// the filter's Riccati equation
    ///
    /// `P = Ā P Āᵀ − Ā P C2ᵀ (C2 P C2ᵀ + I)⁻¹ C2 P Āᵀ + B̄B̄ᵀ + Q`
    ///
    /// (the fixed point of [`Self::step`]'s recursion: d-free measurements whitened), and the
    /// gain is frozen at `K = P C2ᵀ (C2 P C2ᵀ + I)⁻¹`. Solved by the structure-preserving
    /// doubling algorithm (Chu, Fan & Lin 2005, "A structure-preserving doubling algorithm
    /// for discrete-time algebraic Riccati equations", Linear Algebra Appl. 396) applied to
    /// the dual (control) form `A = Āᵀ, G = C2ᵀC2, H = B̄B̄ᵀ + Q`: `A ← A(I + GH)⁻¹A`,
    /// `G ← G + A(I + GH)⁻¹GAᵀ`, `H ← H + AᵀH(I + GH)⁻¹A`, H → P quadratically. Returns
    /// false (and leaves the filter as it was) if the doubling does not converge.
    pub fn settle(&mut self) -> bool {
        let Some(p) = self.riccati_solution() else {
            return false;
        };
        let Some(chol) = p.cholesky() else {
            return false;
        };
        let m = self.c2_rows.len();
        let c2 = DMatrix::from_fn(m, N, |j, i| self.c2_rows[j][i]);
        let pc = DMatrix::from_fn(N, N, |i, j| p[(i, j)]) * c2.transpose();
        let innovation_cov = &c2 * &pc + DMatrix::<f64>::identity(m, m);
        let Some(inv) = innovation_cov.cholesky().map(|c| c.inverse()) else {
            return false;
        };
        self.s = chol.l();
        self.steady_gain = Some(Steady::new(pc * inv, &self.c2_rows, &self.w2));
        true
    }

    /// The stabilising solution of the prior covariance's Riccati equation ([`Self::settle`]),
    /// or `None` when the doubling does not converge or its answer does not satisfy the
    /// equation to [`RICCATI_RESIDUAL`] of the solution's largest entry.
    pub fn riccati_solution(&self) -> Option<SMatrix<f64, N, N>> {
        // The sensors cannot see a roll or pitch offset of body and road together (nor,
        // without its prior, the warp): a marginally stable mode that is unobservable, along
        // which P grows without bound (by q per step) and the doubling diverges. Discounting
        // Ā by ρ = 1 − 1e-5 holds that growth at q/(2·1e-5) — what a run of 5·10⁴ steps
        // accumulates — and changes the observable modes by 1e-5 of themselves.
        let a0 = self.a_bar.transpose() * (1.0 - 1e-5);
        let mut a = a0;
        let mut g = SMatrix::<f64, N, N>::zeros();
        for c in &self.c2_rows {
            g += c * c.transpose();
        }
        let h0 = self.b_bar_outer + self.q;
        let mut h = h0;
        let eye = SMatrix::<f64, N, N>::identity();
        let g0 = g;
        // The doubling's answer, checked against the equation itself: where an unobservable
        // mode is a double integrator (the warp, without its prior), P spans 17 orders of
        // magnitude and the doubling's rounding in its huge part swamps the observable part
        // (a relative residual of 1e-5–1e-4 on the linear plant, against 1e-10 elsewhere); the
        // filter's recursion is then the safe way to its steady state.
        let solves = |p: &SMatrix<f64, N, N>| {
            let Some(w) = (eye + g0 * p).try_inverse() else {
                return false;
            };
            let next = a0.transpose() * p * w * a0 + h0;
            (next - p).amax() <= RICCATI_RESIDUAL * p.amax()
        };
        for _ in 0..100 {
            let w = (eye + g * h).try_inverse()?;
            let wa = w * a;
            let h_next = h + a.transpose() * h * wa;
            let g_next = g + a * w * g * a.transpose();
            a = a * wa;
            let change = (h_next - h).amax();
            h = (h_next + h_next.transpose()) * 0.5;
            g = (g_next + g_next.transpose()) * 0.5;
            if !h.iter().all(|v| v.is_finite()) {
                return None;
            }
            if change <= 1e-12 * h.amax() {
                return solves(&h).then_some(h);
            }
        }
        None
    }

    /// Skip computing the error covariances of each step (they are reported as zero):
    /// the estimator needs only the estimates.
    pub fn without_covariances(mut self) -> Self {
        self.covariances = false;
        self
    }

    /// Process measurement `y` (SI); returns the estimates and advances to the next prior.
    pub fn step(&mut self, y: &DVector<f64>) -> GdmStep<N> {
        if let Some(st) = &mut self.steady_gain {
            st.buffer_x.gemv(1.0, &st.measurement_map, y, 0.0);
            st.buffer_z1.gemv(1.0, &self.w1, y, 0.0);
            let mut x = st.state_map * self.x;
            for i in 0..N {
                x[i] += st.buffer_x[i];
            }
            self.x = x;
            let z1v = SVector::<f64, 4>::from_fn(|i, _| st.buffer_z1[i]);
            let d = self.t_inv * (z1v - self.c1 * self.x);
            let out = GdmStep {
                x: self.x,
                d,
                p_x: SMatrix::zeros(),
                p_d: SMatrix::zeros(),
            };
            self.x = self.a_bar * self.x + self.g_t_inv * z1v;
            return out;
        }
        let z1 = &self.w1 * y;
        let z2 = &self.w2 * y;
        // Potter's square-root update with each d-free, whitened scalar measurement.
        for j in 0..self.c2_rows.len() {
            let c = self.c2_rows[j];
            let innovation = z2[j] - c.dot(&self.x);
            let phi = self.s.transpose() * c;
            let alpha = phi.norm_squared() + 1.0;
            let s_phi = self.s * phi;
            self.x += s_phi * (innovation / alpha);
            self.s -= s_phi * phi.transpose() * (1.0 / (alpha + alpha.sqrt()));
        }
        let c1x = self.c1 * self.x;
        let z1v = SVector::<f64, 4>::from_fn(|i, _| z1[i]);
        let d = self.t_inv * (z1v - c1x);
        let (p_x, p_d) = if self.covariances {
            let p_x = self.s * self.s.transpose();
            let inner = self.c1 * p_x * self.c1.transpose() + SMatrix::<f64, 4, 4>::identity();
            (p_x, self.t_inv * inner * self.t_inv.transpose())
        } else {
            (SMatrix::zeros(), SMatrix::zeros())
        };
        let out = GdmStep {
            x: self.x,
            d,
            p_x,
            p_d,
        };
        // Time update: x⁻ = Φ x̂ + G d̂ and P⁻ = (ĀS)(ĀS)ᵀ + B̄B̄ᵀ + Q with Ā = Φ − G T⁻¹C1,
        // B̄ = −G T⁻¹: a sum of outer products, positive definite (≥ Q) to rounding, so its
        // Cholesky factor is the new square root. (A QR of [ĀS | B̄ | Q^½]ᵀ gives the same
        // factor at twice the cost; it is the fallback should rounding ever defeat Cholesky.)
        self.x = self.a_bar * self.x + self.g_t_inv * z1v;
        let a_s = self.a_bar * self.s;
        let prior = a_s * a_s.transpose() + self.b_bar_outer + self.q;
        self.s = match prior.cholesky() {
            Some(c) => c.l(),
            None => {
                let mut f = DMatrix::<f64>::zeros(N + 4 + N, N);
                f.view_mut((0, 0), (N, N)).copy_from(&a_s.transpose());
                f.view_mut((N, 0), (4, N))
                    .copy_from(&self.b_bar.transpose());
                f.view_mut((N + 4, 0), (N, N)).copy_from(&self.q_sqrt);
                let r = f.qr().r();
                SMatrix::<f64, N, N>::from_fn(|i, j| r[(j, i)])
            }
        };
        // Every 50 steps: has the prior square root moved by less than 5e-5 of itself
        // (1e-6 per step) since the last look?
        self.steps += 1;
        let before = if self.steady_state && self.steps % 50 == 0 {
            self.last_prior.replace(self.s)
        } else {
            None
        };
        if let Some(before) = before
            && (self.s - before).amax() <= 5e-5 * before.amax()
        {
            let p = self.s * self.s.transpose();
            let m = self.c2_rows.len();
            let c2 = DMatrix::from_fn(m, N, |j, i| self.c2_rows[j][i]);
            let pc = DMatrix::from_fn(N, N, |i, j| p[(i, j)]) * c2.transpose();
            let innovation_cov = &c2 * &pc + DMatrix::<f64>::identity(m, m);
            if let Some(inv) = innovation_cov.cholesky().map(|c| c.inverse()) {
                self.steady_gain = Some(Steady::new(pc * inv, &self.c2_rows, &self.w2));
            }
        }
        out
    }
}

/// DKF-UI as an [`Estimator`]: the config, the car it models, and the run's noise case.
#[derive(Debug, Clone)]
pub struct DkfUi {
    pub config: DkfUiConfig,
    pub vehicle: VehicleParams,
    /// The run's noise case (for `r_si: "from-noise"`).
    pub noise: NoiseCase,
    /// The run was made by the linear plant: the plant's own linearisation
    /// (`"model": "linearised"`) is then the Table 2 car, whatever the vehicle's
    /// `nonlinear` section says.
    pub plant_is_linear: bool,
}

/// The online estimate of each measurement's white-noise variance: the running mean of
/// `(y_k − 2y_{k−1} + y_{k−2})²/6` (white noise of variance σ² gives 6σ² there; the smooth
/// part of a body signal sampled at 1 kHz almost nothing). Reported after 50, 100, 200, …
/// samples, then once every `every`.
struct NoiseFloor {
    history: Vec<[f64; 2]>,
    sums: Vec<f64>,
    count: usize,
    seen: usize,
    every: usize,
}

impl NoiseFloor {
    fn new(columns: usize, every: usize) -> Self {
        NoiseFloor {
            history: vec![[0.0; 2]; columns],
            sums: vec![0.0; columns],
            count: 0,
            seen: 0,
            every: every.max(1),
        }
    }

    /// Take one sample; every `every` samples, the variances (floored at `floor`).
    fn push(&mut self, y: &[f64], floor: f64) -> Option<Vec<f64>> {
        for (j, v) in y.iter().enumerate() {
            let [a, b] = self.history[j];
            if self.seen >= 2 {
                let d = v - 2.0 * a + b;
                self.sums[j] += d * d / 6.0;
            }
            self.history[j] = [*v, a];
        }
        if self.seen >= 2 {
            self.count += 1;
        }
        self.seen += 1;
        // Early and then once a second: after 50, 100, 200, … samples up to `every`.
        let due = if self.seen < self.every {
            self.seen % 50 == 0 && (self.seen / 50).is_power_of_two()
        } else {
            self.seen % self.every == 0
        };
        (due && self.count > 0).then(|| {
            self.sums
                .iter()
                .map(|s| (s / self.count as f64).max(floor))
                .collect()
        })
    }
}

/// Static tyre load per kg of sprung mass at each wheel (wheel order): the extra mass at the
/// vehicle's centre of gravity.
fn static_load_per_kg(vehicle: &VehicleParams) -> PerWheel<f64> {
    let heavier = VehicleParams {
        sprung_mass_kg: vehicle.sprung_mass_kg + 1.0,
        ..vehicle.clone()
    };
    let (a, b) = (vehicle.static_tire_force_n(), heavier.static_tire_force_n());
    PerWheel::from_fn(|w| b[w] - a[w])
}

/// Number of states of the filter whose accelerations see the road's rate: the car's, then
/// the two previous road inputs.
pub const NA: usize = NX + 8;

/// The backward difference of the road's rate at sample k, `Σ_j c_j d_{k−j} / T`, of
/// order 1 or 2 (`road_rate_order`).
fn road_rate_weights(order: u8) -> [f64; 3] {
    match order {
        1 => [1.0, -1.0, 0.0],
        _ => [1.5, -2.0, 0.5],
    }
}

/// The discrete system a [`DkfUi`] runs on.
#[derive(Debug, Clone)]
pub enum FilterSystem {
    /// The paper's form: the road heights are the unknown input (ZOH or FOH; for FOH the
    /// filter's coordinates are ξ = x − Γ1 d, so x = ξ + Γ1 d).
    Heights {
        sys: UnknownInputSystem<NX>,
        gamma1: SMatrix<f64, NX, 4>,
    },
    /// A model whose accelerations see the road's rate (tyre damping), FOH: over a step the
    /// road is linear, `ṙ = (d_{k+1} − d_k)/T` in the state equation, and the accelerations
    /// at sample k see the backward difference `Σ_j c_j d_{k−j} / T` of `road_rate_order`
    /// ([`road_rate_weights`]), so the two previous inputs are eight more states
    /// (`[ξ; d_{k−1}; d_{k−2}]`, copied exactly) and `y_k = C ξ_k + H d_k + F (c_1 d_{k−1} +
    /// c_2 d_{k−2})`.
    PreviousInput {
        sys: UnknownInputSystem<NA>,
        gamma1: SMatrix<f64, NX, 4>,
        /// The backward difference's weights `c_j`.
        rate_weights: [f64; 3],
    },
}

impl FilterSystem {
    /// The system of the paper's form (tests and studies of the filter itself).
    pub fn heights(self) -> Option<(UnknownInputSystem<NX>, SMatrix<f64, NX, 4>)> {
        match self {
            FilterSystem::Heights { sys, gamma1 } => Some((sys, gamma1)),
            FilterSystem::PreviousInput { .. } => None,
        }
    }
}

impl DkfUi {
    /// The linear car the filter models.
    pub fn car(&self) -> Result<LinearFullCar> {
        self.car_of(&self.vehicle)
    }

    /// The warp prior's standard deviation, if the filter takes it: the prior holds the drift
    /// that the plant's mismatch with the linear model integrates along the invisible warp, so
    /// on a run of the linear plant — whose own linearisation is the model itself — it is
    /// left out (and with it the preview).
    fn warp_prior(&self) -> Option<f64> {
        self.config.warp_prior_m.filter(|_| !self.plant_is_linear)
    }

    /// Number of rows of the filter's measurement: the measurements, then the priors'
    /// pseudo-measurements.
    fn rows(&self) -> usize {
        self.config.measurements.len() + usize::from(self.warp_prior().is_some())
    }

    /// Measurement rows `y = C [x; r] + H d`: C over the car's states and the road heights
    /// (`C_r`), and the measurement noise variances.
    fn measurement_model(
        &self,
        car: &LinearFullCar,
    ) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
        let p = self.rows();
        let mut c = DMatrix::<f64>::zeros(p, NX);
        let mut c_road = DMatrix::<f64>::zeros(p, 4);
        let mut c_rate = DMatrix::<f64>::zeros(p, 4);
        let mut r = DVector::<f64>::zeros(p);
        for (i, name) in self.config.measurements.iter().enumerate() {
            let (observed, _) = measurement_row(name).expect("validated");
            match observed {
                Observed::State(j) => c[(i, j)] = 1.0,
                Observed::Acceleration(row) => {
                    for j in 0..NX {
                        c[(i, j)] = car.a[(NQ + row, j)];
                    }
                    for j in 0..4 {
                        c_road[(i, j)] = car.b[(NQ + row, j)];
                        c_rate[(i, j)] = car.b_rate[(NQ + row, j)];
                    }
                }
            }
            r[i] = match &self.config.r_si {
                NoiseSpec::Scalar(v) => *v,
                // Until the first estimate (50 samples): trust no measurement much.
                NoiseSpec::Named(n) if n == "from-data" => 1.0f64.max(self.config.r_floor_si),
                NoiseSpec::Named(_) => {
                    noise_variance_si(name, self.noise).max(self.config.r_floor_si)
                }
            };
        }
        if let Some(sigma) = self.warp_prior() {
            let i = p - 1;
            for (j, v) in warp_travel_row(&self.vehicle).iter().enumerate() {
                c[(i, j)] = *v;
            }
            r[i] = sigma * sigma;
        }
        (c, c_road, c_rate, r)
    }

    /// The filter's system for sample time `dt_s`.
    pub fn system(&self, dt_s: f64) -> Result<FilterSystem> {
        let car = self.car()?;
        self.system_of(&car, dt_s)
    }

    fn system_of(&self, car: &LinearFullCar, dt_s: f64) -> Result<FilterSystem> {
        let (c, c_road, c_rate, r) = self.measurement_model(car);
        let q_of = |i: usize| {
            if i < NQ {
                self.config.q_displacement_si
            } else {
                self.config.q_rate_si
            }
        };
        let hold = match self.config.hold {
            HoldName::Zoh => Hold::Zoh,
            HoldName::Foh => Hold::Foh,
        };
        let dm = car.discretize(dt_s, hold);
        // FOH, x_{k+1} = Φx + Γ0 d_k + Γ1 d_{k+1}: with ξ = x − Γ1 d the system takes the
        // standard form ξ_{k+1} = Φξ + (ΦΓ1 + Γ0) d_k, y = Cξ + (CΓ1 + H) d.
        let gamma1 = dm.gamma1;
        let g = dm.phi * gamma1 + dm.gamma0;
        let rate = c_rate / dt_s;
        let h = &c_road + &rate + &c * DMatrix::from_fn(NX, 4, |i, j| gamma1[(i, j)]);
        if car.extras.tire_damping_nspm > 0.0 {
            if self.config.hold == HoldName::Zoh {
                return Err(Error::Invalid(
                    "DKF-UI: a model with tyre damping sees the road's rate, which a zero-order hold \
                     makes impulsive; use \"hold\": \"foh\""
                        .into(),
                ));
            }
            let p = c.nrows();
            let rate_weights = road_rate_weights(self.config.road_rate_order);
            let [c0, c1, c2] = rate_weights;
            let h = &c_road + &rate * c0 + &c * DMatrix::from_fn(NX, 4, |i, j| gamma1[(i, j)]);
            // d_{k−1} ← d_k (the input matrix), d_{k−2} ← d_{k−1}.
            let mut a = SMatrix::<f64, NA, NA>::zeros();
            a.fixed_view_mut::<NX, NX>(0, 0).copy_from(&dm.phi);
            a.fixed_view_mut::<4, 4>(NX + 4, NX).fill_with_identity();
            let mut g_aug = SMatrix::<f64, NA, 4>::zeros();
            g_aug.fixed_view_mut::<NX, 4>(0, 0).copy_from(&g);
            g_aug.fixed_view_mut::<4, 4>(NX, 0).fill_with_identity();
            let mut c_aug = DMatrix::<f64>::zeros(p, NA);
            c_aug.view_mut((0, 0), (p, NX)).copy_from(&c);
            c_aug.view_mut((0, NX), (p, 4)).copy_from(&(&rate * c1));
            c_aug.view_mut((0, NX + 4), (p, 4)).copy_from(&(&rate * c2));
            let q = SVector::<f64, NA>::from_fn(|i, _| {
                if i < NX {
                    q_of(i)
                } else {
                    self.config.q_road_si
                }
            });
            return Ok(FilterSystem::PreviousInput {
                sys: UnknownInputSystem {
                    a,
                    g: g_aug,
                    c: c_aug,
                    h,
                    q,
                    r,
                },
                gamma1,
                rate_weights,
            });
        }
        Ok(FilterSystem::Heights {
            sys: UnknownInputSystem {
                a: dm.phi,
                g,
                c,
                h,
                q: SVector::from_fn(|i, _| q_of(i)),
                r,
            },
            gamma1,
        })
    }
}

/// The warp prior's row over the car's displacements `q`: the wheels' warp relative to the
/// body, `Σ ± (z_u − z_c)` with the signs of `lf − lr − rf + rr` (the body's corners, a plane,
/// have no warp of their own).
pub fn warp_travel_row(vehicle: &VehicleParams) -> SVector<f64, NQ> {
    let mut row = SVector::<f64, NQ>::zeros();
    for (w, sign) in Wheel::ALL.into_iter().zip(warp_signs()) {
        let t = crate::vehicle::linear::corner_row(vehicle.corner_x_m(w), vehicle.corner_y_m(w));
        for j in 0..3 {
            row[j] -= sign * t[j];
        }
        row[zu_index(w)] += sign;
    }
    row
}

/// The dampers' own law in the wheel-balance force (`asymmetric_dampers_hz`): per wheel, the
/// law's force beyond the linear model's effective rate at the estimated travel rate,
/// through a first-order high-pass (its rectified mean is the plant's settling on its
/// springs), less the four wheels' mean (the body's heave balance is measured and the linear
/// model's suspension forces keep it: the law moves force between the wheels, not their sum).
struct DamperLaw {
    laws: [Option<crate::vehicle::params::DamperParams>; 4],
    /// The model's effective rate per wheel, N·s/m.
    effective_nspm: [f64; 4],
    corners_m: [(f64, f64); 4],
    /// The high-pass's α = RC/(RC + T).
    alpha: f64,
    /// `[input, output]` of the last sample per wheel.
    state: [[f64; 2]; 4],
}

impl DamperLaw {
    fn new(
        laws: [Option<crate::vehicle::params::DamperParams>; 4],
        modelled: &VehicleParams,
        dt: f64,
        corner_hz: Option<f64>,
    ) -> Self {
        DamperLaw {
            laws,
            effective_nspm: Wheel::ALL.map(|w| modelled.axle(w).damping_nspm),
            corners_m: Wheel::ALL.map(|w| (modelled.corner_x_m(w), modelled.corner_y_m(w))),
            alpha: corner_hz.map_or(0.0, |hz| {
                let rc = 1.0 / (std::f64::consts::TAU * hz);
                rc / (rc + dt)
            }),
            state: [[0.0; 2]; 4],
        }
    }

    /// The correction to each wheel's suspension force for the car's state `x` (zero where
    /// a wheel has no law).
    fn forces(&mut self, x: &SVector<f64, NX>) -> [f64; 4] {
        let mut out = [0.0f64; 4];
        for w in Wheel::ALL {
            let i = w.index();
            let Some(d) = self.laws[i].as_ref() else {
                continue;
            };
            let (cx, cy) = self.corners_m[i];
            let rate = x[NQ + zu_index(w)] - corner_height(&x.as_slice()[NQ..2 * NQ], cx, cy);
            let law = if rate > 0.0 {
                d.bump_nspm
            } else {
                d.rebound_nspm
            };
            let extra = (law - self.effective_nspm[i]) * rate;
            let [last_in, last_out] = self.state[i];
            out[i] = self.alpha * (last_out + extra - last_in);
            self.state[i] = [extra, out[i]];
        }
        let heave = out.iter().sum::<f64>() / 4.0;
        out.map(|v| v - heave)
    }
}

/// What [`DkfUi::filter_run`] reads of a run: the measurement columns with their factors to
/// SI, the measured speed (for the warp preview), the sprung mass track (for the payload),
/// the sample time and the number of samples.
#[derive(Clone, Copy)]
struct RunSignals<'a> {
    columns: &'a [(&'a [f64], f64)],
    speed: Option<&'a [f64]>,
    sprung_mass_kg: Option<&'a [f64]>,
    /// The longitudinal acceleration from the measured speed, m/s², when the load transfer
    /// is the model's known input (`"load_transfer_model": "pitch-moment"`).
    accel_mps2: Option<&'a [f64]>,
    dt: f64,
    n: usize,
}

/// The filter of a run, on its [`FilterSystem`].
enum Filter {
    Heights {
        gdm: Box<SquareRootGdm<NX>>,
        sys: Box<UnknownInputSystem<NX>>,
        gamma1: SMatrix<f64, NX, 4>,
    },
    PreviousInput {
        gdm: Box<SquareRootGdm<NA>>,
        sys: Box<UnknownInputSystem<NA>>,
        gamma1: SMatrix<f64, NX, 4>,
        rate_weights: [f64; 3],
        dt_s: f64,
    },
}

/// A filter's estimates of one step in the car's coordinates.
struct FilterStep {
    /// The car's state x̂_k.
    x: SVector<f64, NX>,
    /// Road heights r̂_k.
    road: SVector<f64, 4>,
    /// Road rates, the model's backward difference of r̂ (zero for a model without tyre
    /// damping).
    road_rate: SVector<f64, 4>,
}

impl Filter {
    /// Start at state `x0` on road heights `r0` with P0 = p0·I.
    fn new(
        system: FilterSystem,
        x0: SVector<f64, NX>,
        r0: SVector<f64, 4>,
        p0: f64,
        dt_s: f64,
    ) -> Result<Self> {
        Ok(match system {
            FilterSystem::Heights { sys, gamma1 } => Filter::Heights {
                gdm: Box::new(
                    SquareRootGdm::new(&sys, x0 - gamma1 * r0, p0)?
                        .without_covariances()
                        .with_steady_state(),
                ),
                sys: Box::new(sys),
                gamma1,
            },
            FilterSystem::PreviousInput {
                sys,
                gamma1,
                rate_weights,
            } => {
                let mut x = SVector::<f64, NA>::zeros();
                x.fixed_rows_mut::<NX>(0).copy_from(&(x0 - gamma1 * r0));
                x.fixed_rows_mut::<4>(NX).copy_from(&r0);
                x.fixed_rows_mut::<4>(NX + 4).copy_from(&r0);
                Filter::PreviousInput {
                    gdm: Box::new(
                        SquareRootGdm::new(&sys, x, p0)?
                            .without_covariances()
                            .with_steady_state(),
                    ),
                    sys: Box::new(sys),
                    gamma1,
                    rate_weights,
                    dt_s,
                }
            }
        })
    }

    /// Change the measurement-noise variances of the first `r.len()` rows (the measurements;
    /// the priors' rows keep theirs), keeping the estimate and its covariance.
    fn retune(&mut self, r: &[f64]) -> Result<()> {
        fn apply<const N: usize>(
            gdm: &mut SquareRootGdm<N>,
            sys: &mut UnknownInputSystem<N>,
            r: &[f64],
        ) -> Result<()> {
            sys.r.rows_mut(0, r.len()).copy_from_slice(r);
            let mut fresh = SquareRootGdm::new(sys, gdm.x, 1.0)?
                .without_covariances()
                .with_steady_state();
            fresh.s = gdm.s;
            *gdm = fresh;
            Ok(())
        }
        match self {
            Filter::Heights { gdm, sys, .. } => apply(gdm, sys, r),
            Filter::PreviousInput { gdm, sys, .. } => apply(gdm, sys, r),
        }
    }

    /// Jump to the steady state ([`SquareRootGdm::settle`]); false if it could not.
    fn settle(&mut self) -> bool {
        match self {
            Filter::Heights { gdm, .. } => gdm.settle(),
            Filter::PreviousInput { gdm, .. } => gdm.settle(),
        }
    }

    fn measurements(&self) -> usize {
        match self {
            Filter::Heights { gdm, .. } => gdm.measurements(),
            Filter::PreviousInput { gdm, .. } => gdm.measurements(),
        }
    }

    fn step(&mut self, y: &DVector<f64>) -> FilterStep {
        match self {
            Filter::Heights { gdm, gamma1, .. } => {
                let s = gdm.step(y);
                FilterStep {
                    x: s.x + *gamma1 * s.d,
                    road: s.d,
                    road_rate: SVector::zeros(),
                }
            }
            Filter::PreviousInput {
                gdm,
                gamma1,
                rate_weights: [c0, c1, c2],
                dt_s,
                ..
            } => {
                let s = gdm.step(y);
                let previous = s.x.fixed_rows::<4>(NX);
                let before = s.x.fixed_rows::<4>(NX + 4);
                FilterStep {
                    x: s.x.fixed_rows::<NX>(0).into_owned() + *gamma1 * s.d,
                    road: s.d,
                    road_rate: (s.d * *c0 + previous * *c1 + before * *c2) / *dt_s,
                }
            }
        }
    }
}

impl Estimator for DkfUi {
    fn label(&self) -> String {
        format!(
            "DKF-UI ({}, {:?} forces)",
            match self.config.hold {
                HoldName::Zoh => "ZOH",
                HoldName::Foh => "FOH",
            },
            self.config.force_formula
        )
    }

    fn estimate(&mut self, run: &Table, source: &str) -> Result<Estimates> {
        let dt = sample_time_s(run, source)?;
        let columns: Vec<(&[f64], f64)> = self
            .config
            .measurements
            .iter()
            .map(|name| {
                let column = run.column(name, source)?;
                super::check_measurement(name, column, source)?;
                Ok((column, measurement_row(name).expect("validated").1))
            })
            .collect::<Result<_>>()?;
        let mut x0 = SVector::<f64, NX>::zeros();
        let mut d0 = SVector::<f64, 4>::zeros();
        if self.config.x0 == InitialState::FromRun {
            let first = |name: &str| -> Result<f64> {
                let column = run.get(name).ok_or_else(|| {
                    Error::Invalid(format!(
                        "{source}: missing column `{name}`: the DKF-UI's \"x0\": \"from-run\" starts the filter at the run's true initial state, which only a simulated run has; for a logged run use configs/dkfui/log.json (\"x0\": \"zero\"), or configs/fusion/wheels-log.json for the fusion"
                    ))
                })?;
                Ok(column[0])
            };
            x0[ZS] = first("zs_m")?;
            x0[ROLL] = first("roll_rad")?;
            x0[PITCH] = first("pitch_rad")?;
            x0[NQ + ZS] = first("zs_dot_mps")?;
            x0[NQ + ROLL] = units::rad_from_deg(first("roll_rate_dps")?);
            x0[NQ + PITCH] = units::rad_from_deg(first("pitch_rate_dps")?);
            for w in Wheel::ALL {
                x0[zu_index(w)] = first(&wheel_column("zu", w, "m"))?;
                d0[w.index()] = first(&wheel_column("road", w, "m"))?;
            }
        }
        let n = run.rows();
        let payload = if self.config.estimate_payload {
            Some(self.sprung_mass_track(run, source, dt)?)
        } else {
            None
        };
        // The preview gives the warp prior its value: without the prior's row it has none.
        let speed = if self.config.warp_preview && self.warp_prior().is_some() {
            let v = run.get("meas_speed_mps").ok_or_else(|| {
                Error::Invalid(format!(
                    "{source}: DKF-UI warp_preview needs the column meas_speed_mps (the car's measured speed); add it to the run or set \"warp_preview\": false in the DKF-UI config"
                ))
            })?;
            super::check_measurement("meas_speed_mps", v, source)?;
            Some(v)
        } else {
            None
        };
        let known_accel = match (self.config.load_transfer, self.config.load_transfer_model) {
            (true, LoadTransferModel::PitchMoment) => {
                Some(self.load_transfer().accel_mps2(run, source)?)
            }
            _ => None,
        };
        let signals = RunSignals {
            columns: &columns,
            speed,
            sprung_mass_kg: payload.as_deref(),
            accel_mps2: known_accel.as_deref(),
            dt,
            n,
        };
        let mut out = self.filter_run(&self.vehicle, &signals, x0, d0)?;
        if self.config.load_transfer && known_accel.is_none() {
            self.load_transfer().add(run, source, &mut out)?;
        }
        if let Some(m) = payload {
            push_payload_columns(&self.vehicle, m, &mut out);
        }
        Ok(out)
    }
}

/// What a payload estimate believes, for a user to watch it converge: `est_static_fz_{w}_n`
/// (the static load per wheel of the sprung mass `m`) and `est_sprung_mass_kg`.
fn push_payload_columns(vehicle: &VehicleParams, m: Vec<f64>, out: &mut Estimates) {
    let nominal = vehicle.static_tire_force_n();
    let per_kg = static_load_per_kg(vehicle);
    for w in Wheel::ALL {
        out.extra.push((
            wheel_column("est_static_fz", w, "n"),
            m.iter()
                .map(|kg| nominal[w] + (kg - vehicle.sprung_mass_kg) * per_kg[w])
                .collect(),
        ));
    }
    out.extra.push(("est_sprung_mass_kg".into(), m));
}

/// The longitudinal load transfer from the measured speed `meas_speed_mps`, added to the
/// forces of an estimator that does not know the car accelerates (the DKF-UI's quasi-static
/// `load_transfer`, the LSTMs' load-transfer option): the car (mass, CG height, wheelbase),
/// the form ([`LoadTransferModel`]) and how the acceleration is taken from the speed.
#[derive(Debug, Clone)]
pub struct LoadTransfer {
    pub vehicle: VehicleParams,
    /// Corner of the speed's low-pass for the quasi-static form, Hz
    /// (`load_transfer_lowpass_hz`).
    pub lowpass_hz: f64,
    /// `quasi-static`: `∓ m a_x h / (2 l)` (front −, rear +); `pitch-moment`: the tyre-force
    /// change of the linear car's response to the pitch moment ([`PitchMomentResponse`]),
    /// the same transfer with the suspension's dynamics.
    pub model: LoadTransferModel,
    /// The Kalman filter's jerk density for `pitch-moment` (`load_transfer_jerk_psd`).
    pub jerk_psd: f64,
}

impl LoadTransfer {
    /// For `vehicle` as the DKF-UI config `config` takes it.
    pub fn of_config(vehicle: VehicleParams, config: &DkfUiConfig) -> LoadTransfer {
        LoadTransfer {
            vehicle,
            lowpass_hz: config.load_transfer_lowpass_hz,
            model: config.load_transfer_model,
            jerk_psd: config.load_transfer_jerk_psd,
        }
    }

    /// The quasi-static form for `vehicle` with the default DKF-UI's low-pass corner
    /// (`configs/dkfui/default.json`): what the LSTMs' forces take. (The dynamic form adds
    /// to an LSTM's forces what its own output already holds of the transfer's transient:
    /// selection seeds 201–205, fusion `configs/fusion/wheels.json`, noise case 2 45 → 47 N,
    /// 60→70→60 km/h 89 → 90 N.)
    pub fn with_default_lowpass(vehicle: VehicleParams) -> LoadTransfer {
        LoadTransfer::quasi_static(vehicle, DkfUiConfig::strongest().load_transfer_lowpass_hz)
    }

    /// The quasi-static form for `vehicle`, the speed low-passed at `lowpass_hz`.
    pub fn quasi_static(vehicle: VehicleParams, lowpass_hz: f64) -> LoadTransfer {
        LoadTransfer {
            vehicle,
            lowpass_hz,
            model: LoadTransferModel::QuasiStatic,
            jerk_psd: ten(),
        }
    }

    fn missing(source: &str) -> String {
        format!(
            "{source}: the load transfer needs the column meas_speed_mps (the car's measured speed); add it to the run or set \"load_transfer\": false in the config"
        )
    }

    /// The longitudinal acceleration of `run` from its measured speed, m/s² per sample, as
    /// this form takes it (low-pass and difference, or the Kalman filter).
    pub fn accel_mps2(&self, run: &Table, source: &str) -> Result<Vec<f64>> {
        match self.model {
            LoadTransferModel::QuasiStatic => {
                Ok(
                    super::smoothed_speed(run, source, self.lowpass_hz, || Self::missing(source))?
                        .1,
                )
            }
            LoadTransferModel::PitchMoment => {
                super::kalman_acceleration(run, source, self.jerk_psd, || Self::missing(source))
            }
        }
    }

    /// Add the load transfer to the estimated forces of `run`.
    pub fn add(&self, run: &Table, source: &str, out: &mut Estimates) -> Result<()> {
        let ax = self.accel_mps2(run, source)?;
        match self.model {
            LoadTransferModel::QuasiStatic => {
                let h = cg_height(&self.vehicle)?;
                let gain = self.vehicle.total_mass_kg() * h / (2.0 * self.vehicle.wheelbase_m());
                for (k, a) in ax.iter().enumerate() {
                    for w in Wheel::ALL {
                        let sign = if w.is_front() { -1.0 } else { 1.0 };
                        out.fz_n[w][k] += sign * gain * a;
                    }
                }
            }
            LoadTransferModel::PitchMoment => {
                let dt = sample_time_s(run, source)?;
                let car = DkfUi::default_for(&self.vehicle).car()?;
                let mut response = PitchMomentResponse::new(&car, &self.vehicle, dt)?;
                for (k, &a) in ax.iter().enumerate() {
                    let change = PitchMomentResponse::tyre_forces_n(&car, &response.step(a));
                    for w in Wheel::ALL {
                        out.fz_n[w][k] += change[w.index()];
                    }
                }
            }
        }
        Ok(())
    }
}

fn cg_height(vehicle: &VehicleParams) -> Result<f64> {
    vehicle.cg_height_m().ok_or_else(|| {
        Error::Invalid(
            "DKF-UI: load_transfer needs the vehicle's nonlinear.longitudinal.cg_height_m".into(),
        )
    })
}

/// The response of the filter's linear car to the pitch moment `−h·m·a_x` that accelerating
/// puts on the body (the plant's: the whole car's inertial force at the centre of gravity,
/// the tyres' longitudinal forces at the ground, `h` below it), road heights held at zero:
/// `x_{k+1} = Φ x_k + Γ a_k`, ZOH of the acceleration (exact discretisation).
pub struct PitchMomentResponse {
    phi: SMatrix<f64, NX, NX>,
    gamma: SVector<f64, NX>,
    x: SVector<f64, NX>,
    /// The moment's direct pitch acceleration per m/s² of `a_x`, rad/s² (what a measured
    /// pitch acceleration sees beyond `A x`).
    pitch_acc_per_mps2: f64,
}

impl PitchMomentResponse {
    /// For the linear car `car` of `vehicle` (its CG height and total mass), sampled every
    /// `dt_s` s, at rest.
    pub fn new(car: &LinearFullCar, vehicle: &VehicleParams, dt_s: f64) -> Result<Self> {
        let h = cg_height(vehicle)?;
        let pitch_acc_per_mps2 = -h * vehicle.total_mass_kg() / car.mass[(PITCH, PITCH)];
        let mut aug = DMatrix::<f64>::zeros(NX + 1, NX + 1);
        aug.view_mut((0, 0), (NX, NX)).copy_from(&(car.a * dt_s));
        aug[(NQ + PITCH, NX)] = pitch_acc_per_mps2 * dt_s;
        let e = aug.exp();
        Ok(PitchMomentResponse {
            phi: SMatrix::from_fn(|i, j| e[(i, j)]),
            gamma: SVector::from_fn(|i, _| e[(i, NX)]),
            x: SVector::zeros(),
            pitch_acc_per_mps2,
        })
    }

    /// The response's state at this sample (to the accelerations before it), then take
    /// this sample's acceleration `a_mps2`.
    pub fn step(&mut self, a_mps2: f64) -> SVector<f64, NX> {
        let now = self.x;
        self.x = self.phi * now + self.gamma * a_mps2;
        now
    }

    /// The tyre forces' change in the response's state `x` (road heights zero), N per wheel.
    pub fn tyre_forces_n(car: &LinearFullCar, x: &SVector<f64, NX>) -> [f64; 4] {
        Wheel::ALL.map(|w| {
            let u = zu_index(w);
            -car.tire_stiffness_npm[w] * x[u] - car.extras.tire_damping_nspm * x[NQ + u]
        })
    }

    /// The moment's direct pitch acceleration at `a_mps2`, rad/s².
    pub fn pitch_acc(&self, a_mps2: f64) -> f64 {
        self.pitch_acc_per_mps2 * a_mps2
    }
}

/// The payload option for any estimator that assumes the nominal car's static load (the
/// LSTMs): the sprung mass tracked online from the run's measured heave balance exactly as
/// the DKF-UI's `estimate_payload` does (the suspension of `vehicle` as its linearisation
/// models it, [`super::payload`]), its static load change `(m̂ − m_s)·∂F_static/∂m_s` added
/// to the estimated forces, and the estimate written as `est_static_fz_{w}_n` and
/// `est_sprung_mass_kg`. Needs the body and wheel accelerometers and both gyros.
pub fn add_payload_estimate(
    vehicle: &VehicleParams,
    run: &Table,
    source: &str,
    out: &mut Estimates,
) -> Result<()> {
    let dt = sample_time_s(run, source)?;
    let m = DkfUi::default_for(vehicle).sprung_mass_track(run, source, dt)?;
    let per_kg = static_load_per_kg(vehicle);
    for (w, fz) in out.fz_n.iter_mut() {
        for (f, kg) in fz.iter_mut().zip(&m) {
            *f += (kg - vehicle.sprung_mass_kg) * per_kg[w];
        }
    }
    push_payload_columns(vehicle, m, out);
    Ok(())
}

impl DkfUi {
    /// The default filter (`configs/dkfui/default.json`) on `vehicle`, for a noise-free run of
    /// the nonlinear plant (R is estimated from the data, so the noise case does not matter).
    pub fn default_for(vehicle: &VehicleParams) -> DkfUi {
        DkfUi {
            config: DkfUiConfig::strongest(),
            vehicle: vehicle.clone(),
            noise: NoiseCase::None,
            plant_is_linear: false,
        }
    }

    /// The longitudinal load transfer from the measured speed (config field `load_transfer`).
    fn load_transfer(&self) -> LoadTransfer {
        LoadTransfer::of_config(self.vehicle.clone(), &self.config)
    }

    /// The static sag per kg of extra sprung mass of each measured position (measurement
    /// index, m/kg): `q_s = K⁻¹ (−g e_heave)` of the filter's model.
    fn payload_sag(&self, car: &LinearFullCar, g: f64) -> Result<Vec<(usize, f64)>> {
        let mut weight = SVector::<f64, NQ>::zeros();
        weight[ZS] = -g;
        let q = car.stiffness.lu().solve(&weight).ok_or_else(|| {
            Error::Invalid("DKF-UI: the model's stiffness matrix is singular".into())
        })?;
        Ok(self
            .config
            .measurements
            .iter()
            .enumerate()
            .filter_map(|(i, name)| match measurement_row(name) {
                Some((Observed::State(s), _)) if s < NQ => Some((i, q[s])),
                _ => None,
            })
            .collect())
    }

    /// The sprung mass after each sample from the body's heave balance
    /// ([`super::payload`]), with the suspension of the model the config chooses.
    fn sprung_mass_track(&self, run: &Table, source: &str, dt: f64) -> Result<Vec<f64>> {
        let (params, _) = self.modelled(&self.vehicle)?;
        let column = |name: &str, scale: f64| -> Result<Vec<f64>> {
            let c = run.column(name, source)?;
            super::check_measurement(name, c, source)?;
            Ok(c.iter().map(|v| v * scale).collect())
        };
        let deg = units::rad_from_deg(1.0);
        let body = column("meas_zs_ddot_mps2", 1.0)?;
        let roll = column("meas_roll_rate_dps", deg)?;
        let pitch = column("meas_pitch_rate_dps", deg)?;
        let wheels: Vec<Vec<f64>> = Wheel::ALL
            .iter()
            .map(|w| column(&wheel_column("meas_zu_ddot", *w, "mps2"), 1.0))
            .collect::<Result<_>>()?;
        // The acceleration the fit holds on, from the measured speed where the run has it (a
        // log without it: no hold), low-passed as the fusion's speed gate takes it.
        let accel = match run.get("meas_speed_mps") {
            Some(_) => Some(
                super::smoothed_speed(run, source, self.config.load_transfer_lowpass_hz, || {
                    format!("{source}: no meas_speed_mps")
                })?
                .1,
            ),
            None => None,
        };
        let car = super::payload::HeaveBalance {
            stiffness_npm: std::array::from_fn(|i| params.axle(Wheel::ALL[i]).spring_stiffness_npm),
            damping_nspm: std::array::from_fn(|i| params.axle(Wheel::ALL[i]).damping_nspm),
            corner_x_m: std::array::from_fn(|i| params.corner_x_m(Wheel::ALL[i])),
            corner_y_m: std::array::from_fn(|i| params.corner_y_m(Wheel::ALL[i])),
            nominal_mass_kg: params.sprung_mass_kg,
            // The dampers' own law as the force formula takes it (`asymmetric_dampers_hz`).
            damper_law_nspm: {
                let laws = self.damper_laws(&self.vehicle);
                laws.iter().all(Option::is_some).then(|| {
                    std::array::from_fn(|i| {
                        let d = laws[i].as_ref().expect("all four checked");
                        [d.bump_nspm, d.rebound_nspm]
                    })
                })
            },
        };
        let signals = super::payload::HeaveSignals {
            body_acc: &body,
            roll_rate: &roll,
            pitch_rate: &pitch,
            wheel_acc: std::array::from_fn(|i| wheels[i].as_slice()),
            accel_mps2: accel.as_deref(),
        };
        Ok(super::payload::track_sprung_mass(
            &car,
            &signals,
            dt,
            super::payload::Tracking::default(),
        ))
    }

    /// The dampers' own law per wheel where the config asks for it (`asymmetric_dampers_hz`)
    /// and the vehicle has one (never for a run of the linear plant).
    fn damper_laws(
        &self,
        vehicle: &VehicleParams,
    ) -> [Option<crate::vehicle::params::DamperParams>; 4] {
        Wheel::ALL.map(|w| {
            let n = vehicle.nonlinear.as_ref()?;
            let d = if w.is_front() {
                &n.front_damper
            } else {
                &n.rear_damper
            };
            d.clone()
                .filter(|_| self.config.asymmetric_dampers_hz.is_some() && !self.plant_is_linear)
        })
    }

    /// The car of `vehicle` as the config models it.
    fn car_of(&self, vehicle: &VehicleParams) -> Result<LinearFullCar> {
        let (params, extras) = self.modelled(vehicle)?;
        Ok(LinearFullCar::with_extras(&params, extras))
    }

    /// The parameters and extras of the car the config models: the plant's linearisation,
    /// or Table 2's car (also for a run of the linear plant).
    fn modelled(
        &self,
        vehicle: &VehicleParams,
    ) -> Result<(VehicleParams, crate::vehicle::LinearExtras)> {
        Ok(match self.config.model {
            ModelName::Linearised if !self.plant_is_linear => crate::vehicle::linearise(vehicle)?,
            _ => (vehicle.clone(), Default::default()),
        })
    }

    /// One filter over a run on the car `vehicle`.
    fn filter_run(
        &self,
        vehicle: &VehicleParams,
        signals: &RunSignals,
        x0: SVector<f64, NX>,
        d0: SVector<f64, 4>,
    ) -> Result<Estimates> {
        let RunSignals {
            columns,
            speed,
            sprung_mass_kg,
            accel_mps2,
            dt,
            n,
        } = *signals;
        let (modelled, extras) = self.modelled(vehicle)?;
        let car = LinearFullCar::with_extras(&modelled, extras);
        let mut preview =
            speed.map(|_| WarpPreview::new(&car, &warp_travel_row(vehicle), vehicle.wheelbase_m()));
        let mut previous_road: [f64; 4] = d0.into();
        let system = self.system_of(&car, dt)?;
        // The load transfer as a known input: the model is linear, so the filter runs on the
        // measurements less the known input's response and the response is added back to its
        // state (superposition; exact for the linear model).
        let mut pitch_moment = match accel_mps2 {
            Some(a) => Some((PitchMomentResponse::new(&car, vehicle, dt)?, a)),
            None => None,
        };
        let (c_rows, _, _, _) = self.measurement_model(&car);
        let pitch_acc_rows = self.pitch_acc_rows();
        let steady = self.config.covariance == CovarianceMode::SteadyState;
        let mut filter = Filter::new(system, x0, d0, self.config.p0_si, dt)?;
        // A system whose Riccati equation has no stabilising solution keeps the recursion.
        steady.then(|| filter.settle());
        let mut out = Estimates::default();
        let static_share = static_load_per_kg(vehicle);
        // Measurements, then the pseudo-measurements (zero) of the priors.
        let mut y = DVector::<f64>::zeros(filter.measurements());
        let wheel_acc = self.wheel_accelerometers()?;
        // The dampers' own law for the wheel-balance force (`asymmetric_dampers`), beside the
        // effective rate the model's damping matrix holds.
        let mut dampers = DamperLaw::new(
            self.damper_laws(vehicle),
            &modelled,
            dt,
            self.config.asymmetric_dampers_hz,
        );
        let mut floor = matches!(&self.config.r_si, NoiseSpec::Named(n) if n == "from-data")
            .then(|| NoiseFloor::new(columns.len(), (1.0 / dt).round() as usize));
        let mut tuned_r: Option<Vec<f64>> = None;
        // The payload's weight as a known input: the filter runs about the nominal car's
        // equilibrium, so the measured positions are taken less the static sag of the
        // estimated extra mass (`K q_s = −g e_heave` per kg, the tyres' stiffness in K); the
        // forces then add its static load (`static_share`) as before.
        let sag = match sprung_mass_kg {
            Some(_) => self.payload_sag(&car, vehicle.gravity_mps2)?,
            None => Vec::new(),
        };
        for k in 0..n {
            let extra_kg = sprung_mass_kg.map(|m| m[k] - vehicle.sprung_mass_kg);
            let sag_kg = match (sprung_mass_kg, self.config.payload_sag_threshold_kg) {
                (Some(m), Some(t)) => {
                    let m0 = vehicle.sprung_mass_kg;
                    Some(super::payload::garrote(m[k], m0, t) - m0)
                }
                _ => extra_kg,
            };
            measurements_at(&mut y, columns, k, sag_kg, &sag);
            if let Some(f) = &mut floor
                && let Some(r) = f.push(&y.as_slice()[..columns.len()], self.config.r_floor_si)
            {
                retune_if_moved(&mut filter, r, &mut tuned_r, steady)?;
            }
            if let (Some(p), Some(v)) = (&mut preview, speed) {
                let last = y.len() - 1;
                y[last] = p.target(v[k], dt, &previous_road).unwrap_or(0.0);
            }
            let known = pitch_moment.as_mut().map(|(response, a)| {
                let direct = response.pitch_acc(a[k]);
                (response.step(a[k]), direct)
            });
            if let Some((xu, direct)) = &known {
                y.gemv(-1.0, &c_rows, xu, 1.0);
                pitch_acc_rows.iter().for_each(|&i| y[i] -= direct);
            }
            let FilterStep { x, road, road_rate } = filter.step(&y);
            let x = match &known {
                Some((xu, _)) => x + xu,
                None => x,
            };
            previous_road = road.into();
            let damper_law = dampers.forces(&x);
            let at = ForceInputs {
                car: &car,
                vehicle,
                columns,
                wheel_acc: &wheel_acc,
                damper_law: &damper_law,
                sample: k,
            };
            let payload = extra_kg.map(|kg| (kg, &static_share));
            self.push_estimates(&mut out, &at, &x, (&road, &road_rate), payload);
        }
        Ok(out)
    }

    /// Append one sample's force and road per wheel to `out`; with a payload (extra kg, static
    /// load per kg) the static load of the estimated sprung mass instead of the nominal one
    /// (the extra mass at the nominal centre of gravity).
    fn push_estimates(
        &self,
        out: &mut Estimates,
        at: &ForceInputs,
        x: &SVector<f64, NX>,
        (road, road_rate): (&SVector<f64, 4>, &SVector<f64, 4>),
        payload: Option<(f64, &PerWheel<f64>)>,
    ) {
        for w in Wheel::ALL {
            let road = road[w.index()];
            let fz = self.wheel_force(at, w, x, road, road_rate[w.index()]);
            let fz = match payload {
                Some((extra_kg, static_share)) => fz + extra_kg * static_share[w],
                None => fz,
            };
            out.fz_n[w].push(fz);
            out.road_m[w].push(road);
        }
    }

    /// The measurement rows that observe the pitch acceleration.
    fn pitch_acc_rows(&self) -> Vec<usize> {
        (self.config.measurements.iter().enumerate())
            .filter(|(_, m)| matches!(measurement_row(m), Some((Observed::Acceleration(PITCH), _))))
            .map(|(i, _)| i)
            .collect()
    }

    /// Where each wheel's accelerometer sits among the measurements; an error when the
    /// wheel-balance force formula lacks one.
    fn wheel_accelerometers(&self) -> Result<Vec<Option<usize>>> {
        let wheel_acc: Vec<Option<usize>> = Wheel::ALL
            .iter()
            .map(|w| {
                let name = wheel_column("zu_ddot", *w, "mps2");
                self.config
                    .measurements
                    .iter()
                    .position(|m| m.trim_start_matches("meas_") == name)
            })
            .collect();
        if self.config.force_formula == ForceFormula::WheelBalance
            && wheel_acc.iter().any(Option::is_none)
        {
            return Err(Error::Invalid(
                "DKF-UI: force_formula \"wheel-balance\" needs all four wheel accelerometers among the measurements".into(),
            ));
        }
        Ok(wheel_acc)
    }

    /// Wheel `w`'s normal force at one sample from the filter's state `x` and road estimate
    /// (`road`, `road_rate`), by the configured formula (the nominal static load).
    fn wheel_force(
        &self,
        at: &ForceInputs,
        w: Wheel,
        x: &SVector<f64, NX>,
        road: f64,
        road_rate: f64,
    ) -> f64 {
        let (car, vehicle) = (at.car, at.vehicle);
        let i = w.index();
        let zu = x[zu_index(w)];
        match self.config.force_formula {
            ForceFormula::Consistent => {
                car.static_force_n[w]
                    + car.tire_stiffness_npm[w] * (road - zu)
                    + car.extras.tire_damping_nspm * (road_rate - x[NQ + zu_index(w)])
            }
            ForceFormula::WheelBalance => {
                // m_u z̈_u = F_tyre − F_susp: the suspension's share of the wheel row of
                // K q + C q̇ (the tyre's diagonal terms taken out).
                let (col, scale) = at.columns[at.wheel_acc[i].expect("checked at the start")];
                let u = zu_index(w);
                let mut suspension =
                    -car.tire_stiffness_npm[w] * zu - car.extras.tire_damping_nspm * x[NQ + u];
                for j in 0..NQ {
                    suspension += car.stiffness[(u, j)] * x[j] + car.damping[(u, j)] * x[NQ + j];
                }
                suspension += at.damper_law[i];
                car.static_force_n[w] + car.mass[(u, u)] * col[at.sample] * scale + suspension
            }
            ForceFormula::PaperPrinted => {
                // Eq. 21: N = (l_r/l)·m·g/2 at the front, (l_f/l)·m·g/2 at the rear.
                let (g, l) = (vehicle.gravity_mps2, vehicle.wheelbase_m());
                let axle = vehicle.axle(w);
                let zc = corner_height(
                    &x.as_slice()[..NQ],
                    vehicle.corner_x_m(w),
                    vehicle.corner_y_m(w),
                );
                let lever = if w.is_front() {
                    vehicle.a2_m
                } else {
                    vehicle.a1_m
                };
                let n_static = lever / l * vehicle.sprung_mass_kg * g / 2.0;
                axle.unsprung_mass_kg * g
                    + axle.damping_nspm * (zc - zu)
                    + axle.spring_stiffness_npm * (zc - zu)
                    - axle.tire_stiffness_npm * (zu - road)
                    + n_static
            }
        }
    }
}

/// What a wheel's force needs beside the state at one sample.
struct ForceInputs<'a> {
    car: &'a LinearFullCar,
    vehicle: &'a VehicleParams,
    columns: &'a [(&'a [f64], f64)],
    wheel_acc: &'a [Option<usize>],
    damper_law: &'a [f64; 4],
    sample: usize,
}

/// Sample `k`'s measurements into `y` (each column times its scale); with a payload
/// estimate `extra_kg`, the positions less the static sag of that mass (`sag`: row, m per kg).
fn measurements_at(
    y: &mut DVector<f64>,
    columns: &[(&[f64], f64)],
    k: usize,
    extra_kg: Option<f64>,
    sag: &[(usize, f64)],
) {
    for (i, (col, scale)) in columns.iter().enumerate() {
        y[i] = col[k] * scale;
    }
    if let Some(extra_kg) = extra_kg {
        for &(i, per_kg) in sag {
            y[i] -= extra_kg * per_kg;
        }
    }
}

/// Re-whiten the filter with the measured noise floor `r` only when a variance moved by more
/// than 5 % since the last tuning: a settled filter keeps its steady-state gain.
fn retune_if_moved(
    filter: &mut Filter,
    r: Vec<f64>,
    tuned_r: &mut Option<Vec<f64>>,
    steady: bool,
) -> Result<()> {
    let moved = tuned_r
        .as_ref()
        .is_none_or(|old| r.iter().zip(old).any(|(a, b)| (a / b - 1.0).abs() > 0.05));
    if moved {
        filter.retune(&r)?;
        if steady {
            filter.settle();
        }
        *tuned_r = Some(r);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn the_noise_floor_is_the_variance_of_white_noise_on_a_smooth_signal() {
        // Independent reference: white noise of variance σ² has Var(y_k − 2y_{k−1} + y_{k−2})
        // = (1 + 4 + 1)σ²; a 2 Hz sine of amplitude 1 sampled at 1 kHz adds
        // (2·(1 − cos ωT))²/2 ≈ 3e-8 to it.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let sigma = [0.3, 0.01];
        let mut floor = NoiseFloor::new(2, 1000);
        let mut last = None;
        for k in 0..4000 {
            let t = k as f64 * 1e-3;
            let y: Vec<f64> = sigma
                .iter()
                .map(|s| {
                    (std::f64::consts::TAU * 2.0 * t).sin()
                        + Normal::new(0.0, *s).unwrap().sample(&mut rng)
                })
                .collect();
            if let Some(r) = floor.push(&y, 1e-12) {
                last = Some((k, r));
            }
        }
        let (k, r) = last.unwrap();
        assert_eq!(k, 3999, "estimates once a second after the start-up ones");
        for (s, v) in sigma.iter().zip(&r) {
            let ratio = v / (s * s);
            assert!((ratio - 1.0).abs() < 0.1, "σ {s}: estimate/true {ratio}");
        }
        // Early estimates: after 50, 100, 200, 400, 800 samples.
        let mut early = NoiseFloor::new(1, 1000);
        let due: Vec<usize> = (0..1000)
            .filter(|k| early.push(&[*k as f64 * 1e-3], 1e-12).is_some())
            .collect();
        assert_eq!(due, vec![49, 99, 199, 399, 799, 999]);
    }

    /// The backward differences are exact on the polynomials of their order (Taylor): the
    /// first on a line, the second on a parabola, whose rate at sample k is `2·a·t_k + b`.
    #[test]
    fn the_road_rate_weights_are_exact_to_their_order() {
        let t = 1e-3;
        let rate = |order: u8, f: &dyn Fn(f64) -> f64, k: f64| {
            let w = road_rate_weights(order);
            (0..3).map(|j| w[j] * f((k - j as f64) * t)).sum::<f64>() / t
        };
        let line = |x: f64| 0.3 + 2.0 * x;
        let parabola = |x: f64| 0.3 + 2.0 * x + 500.0 * x * x;
        let k = 7.0;
        assert!((rate(1, &line, k) - 2.0).abs() < 1e-9);
        assert!((rate(2, &line, k) - 2.0).abs() < 1e-9);
        let exact = 2.0 + 1000.0 * k * t;
        assert!((rate(2, &parabola, k) - exact).abs() < 1e-9);
        // The first order is the rate half a step back: off by a·T on the parabola.
        assert!((rate(1, &parabola, k) - (exact - 500.0 * t)).abs() < 1e-9);
    }

    /// The doubling's steady state against two independent references: it satisfies the
    /// (discounted) Riccati equation it solves, and its gain is the gain the square-root
    /// recursion settles to from P0 (the filter of `"covariance": "recursive"`), on the
    /// shipped default's system (the plant's linearisation, 22 states, 9 measurements).
    #[test]
    fn the_steady_state_is_the_riccati_solution_and_the_recursions_limit() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/dkfui/default.json");
        let (config, vehicle) = DkfUiConfig::load(&path).unwrap();
        let dkf = DkfUi {
            config,
            vehicle,
            noise: NoiseCase::Case1,
            plant_is_linear: false,
        };
        let FilterSystem::PreviousInput { mut sys, .. } = dkf.system(1e-3).unwrap() else {
            panic!("the default models tyre damping");
        };
        // R as the online estimate gives it on a case-1 run: each measurement's case-1 variance.
        for (i, m) in dkf.config.measurements.iter().enumerate() {
            sys.r[i] = noise_variance_si(m, NoiseCase::Case1).max(dkf.config.r_floor_si);
        }
        let mut settled = SquareRootGdm::new(&sys, SVector::zeros(), 1e-6).unwrap();
        assert!(settled.settle(), "the doubling converges");
        let p = settled.riccati_solution().unwrap();
        // Residual of P = ρ²Ā(P − PC2ᵀ(C2PC2ᵀ + I)⁻¹C2P)Āᵀ + B̄B̄ᵀ + Q.
        let m = settled.c2_rows.len();
        let n = p.nrows();
        let c2 = DMatrix::from_fn(m, n, |j, i| settled.c2_rows[j][i]);
        let pd = DMatrix::from_fn(n, n, |i, j| p[(i, j)]);
        let s_inv = (&c2 * &pd * c2.transpose() + DMatrix::identity(m, m))
            .try_inverse()
            .unwrap();
        let posterior = &pd - &pd * c2.transpose() * s_inv * &c2 * &pd;
        let a = DMatrix::from_fn(n, n, |i, j| settled.a_bar[(i, j)] * (1.0 - 1e-5));
        let w = DMatrix::from_fn(n, n, |i, j| settled.b_bar_outer[(i, j)] + settled.q[(i, j)]);
        let residual = &a * posterior * a.transpose() + w - &pd;
        assert!(
            residual.amax() <= 1e-9 * pd.amax(),
            "Riccati residual {:e} of |P| {:e}",
            residual.amax(),
            pd.amax()
        );
        // The recursion (measurements play no part in the covariance) until its gain settles
        // (≈ 10⁵ steps with the default's warp prior of 1 m).
        let mut recursive = SquareRootGdm::new(&sys, SVector::zeros(), 1e-6)
            .unwrap()
            .without_covariances()
            .with_steady_state();
        let y = DVector::zeros(recursive.measurements());
        let mut steps = 0;
        while recursive.steady_gain.is_none() && steps < 400_000 {
            recursive.step(&y);
            steps += 1;
        }
        let (k_rec, k_sda) = (
            recursive.steady_gain.unwrap().gain,
            settled.steady_gain.unwrap().gain,
        );
        let diff = (&k_rec - &k_sda).amax();
        assert!(
            diff <= 1e-2 * k_sda.amax(),
            "gains differ by {diff:e} of {:e} (recursion settled after {steps} steps)",
            k_sda.amax()
        );
    }

    #[test]
    fn the_shipped_default_is_valid_and_models_the_plant() {
        let c = DkfUiConfig::strongest();
        c.validate("configs/dkfui/default.json").unwrap();
        assert_eq!(c.model, ModelName::Linearised);
        assert_eq!(c.hold, HoldName::Foh);
        assert_eq!(c.r_si, NoiseSpec::Named("from-data".into()));
        let bad = DkfUiConfig {
            r_si: NoiseSpec::Named("from-sidecar".into()),
            ..c.clone()
        };
        let e = bad.validate("x.json").unwrap_err().to_string();
        assert!(e.contains("r_si") && e.contains("from-data"), "{e}");
        // The preview gives the warp prior its value: no prior, no preview.
        assert!(c.warp_preview);
        let bad = DkfUiConfig {
            warp_prior_m: None,
            ..c.clone()
        };
        let e = bad.validate("x.json").unwrap_err().to_string();
        assert!(
            e.contains("x.json") && e.contains("warp_preview") && e.contains("warp_prior_m"),
            "{e}"
        );
        // The payload's sag threshold needs the payload, and a threshold in kg.
        let bad = DkfUiConfig {
            payload_sag_threshold_kg: Some(80.0),
            ..c.clone()
        };
        let e = bad.validate("x.json").unwrap_err().to_string();
        assert!(
            e.contains("x.json: field payload_sag_threshold_kg") && e.contains("estimate_payload"),
            "{e}"
        );
        let bad = DkfUiConfig {
            payload_sag_threshold_kg: Some(f64::NAN),
            estimate_payload: true,
            ..c.clone()
        };
        let e = bad.validate("x.json").unwrap_err().to_string();
        assert!(
            e.contains("payload_sag_threshold_kg") && e.contains("[0, 1000] kg"),
            "{e}"
        );
        DkfUiConfig {
            payload_sag_threshold_kg: Some(80.0),
            estimate_payload: true,
            ..c
        }
        .validate("x.json")
        .unwrap();
    }

    /// The payload's known input: the static sag per kg at the measured body height is the
    /// statics of the Table 2 car by hand — the extra weight at the CG splits over the axles
    /// by the lever rule (front a2/l, rear a1/l), each side sinks share·g/(2 k_series) with
    /// `k_series = k k_t/(k + k_t)`, and the CG's height is `(a2 z_f + a1 z_r)/l`.
    #[test]
    fn the_payload_sag_is_the_cars_statics() {
        let vehicle = VehicleParams::paper_sedan();
        let filter = DkfUi {
            config: DkfUiConfig::strongest(),
            vehicle: vehicle.clone(),
            noise: NoiseCase::None,
            plant_is_linear: false,
        };
        let car = LinearFullCar::new(&vehicle);
        let g = vehicle.gravity_mps2;
        let sag = filter.payload_sag(&car, g).unwrap();
        let zs = filter
            .config
            .measurements
            .iter()
            .position(|m| m == "meas_zs_m")
            .unwrap();
        assert_eq!(sag.len(), 1, "only the body height is a measured position");
        let (a1, a2, l) = (vehicle.a1_m, vehicle.a2_m, vehicle.wheelbase_m());
        let series = |k: f64, kt: f64| k * kt / (k + kt);
        let zf = -(a2 / l) * g
            / (2.0
                * series(
                    vehicle.front.spring_stiffness_npm,
                    vehicle.front.tire_stiffness_npm,
                ));
        let zr = -(a1 / l) * g
            / (2.0
                * series(
                    vehicle.rear.spring_stiffness_npm,
                    vehicle.rear.tire_stiffness_npm,
                ));
        let want = (a2 * zf + a1 * zr) / l;
        assert_eq!(sag[0].0, zs);
        assert!(
            (sag[0].1 / want - 1.0).abs() < 1e-9,
            "sag {} m/kg, statics {want} m/kg",
            sag[0].1
        );
    }
}
