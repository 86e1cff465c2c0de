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
    /// The LSTM's weight for the road heights, in [0, 1].
    pub lstm_weight_road: f64,
    /// Add the longitudinal load transfer from the measured speed `meas_speed_mps` to the
    /// LSTM's forces ([`super::dkf_ui::LoadTransfer`], with the DKF-UI member's
    /// car): an LSTM trained at constant speed has never seen it; default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub load_transfer: bool,
    /// How the weights were chosen (free text, for the reader).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub chosen: String,
}

/// The two members and the LSTM's weight for the forces and for the roads (in [0, 1]).
pub struct Fusion {
    pub lstm: LstmRunner,
    pub dkf: DkfUi,
    pub lstm_weight_force: f64,
    pub lstm_weight_road: f64,
}

fn streaming() -> String {
    "streaming".into()
}

impl Fusion {
    /// Read and validate a fusion config and load its two members.
    pub fn load(path: &Path) -> Result<Fusion> {
        let c: FusionConfig = crate::io::read_json(path)?;
        let place = path.display().to_string();
        for (name, w) in [
            ("lstm_weight_force", c.lstm_weight_force),
            ("lstm_weight_road", c.lstm_weight_road),
        ] {
            if !(0.0..=1.0).contains(&w) {
                return Err(Error::field(
                    format!("{place}: field {name}"),
                    format!("must lie in [0, 1], got {w}"),
                ));
            }
        }
        let mode = match c.mode.as_str() {
            "streaming" => LstmMode::Streaming,
            "window" => LstmMode::Window,
            m => {
                return Err(Error::field(
                    format!("{place}: field mode"),
                    format!("must be streaming or window, got `{m}`"),
                ));
            }
        };
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut lstm = LstmRunner::load(
            &crate::io::normalize(&dir.join(&c.checkpoint)),
            crate::train::Backend::Flex,
            mode,
        )?;
        let (config, vehicle) = match &c.dkf_ui {
            Some(rel) => DkfUiConfig::load(&crate::io::normalize(&dir.join(rel)))?,
            None => (
                DkfUiConfig::strongest(),
                crate::vehicle::VehicleParams::paper_sedan(),
            ),
        };
        if c.load_transfer {
            // The DKF-UI member's car and low-pass.
            lstm.load_transfer = Some(super::dkf_ui::LoadTransfer {
                vehicle: vehicle.clone(),
                lowpass_hz: config.load_transfer_lowpass_hz,
            });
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
            lstm_weight_road: c.lstm_weight_road,
        })
    }

    /// The convex combination of two estimates of one run, member by member.
    pub fn combine(&self, lstm: Estimates, dkf: Estimates) -> Estimates {
        let mix = |a: &[f64], b: &[f64], w: f64| -> Vec<f64> {
            a.iter()
                .zip(b)
                .map(|(x, y)| w * x + (1.0 - w) * y)
                .collect()
        };
        let mut extra = lstm.extra;
        extra.extend(
            dkf.extra
                .into_iter()
                .map(|(name, v)| (name.replacen("est_", "est_dkf_", 1), v)),
        );
        Estimates {
            fz_n: PerWheel::from_fn(|w| mix(&lstm.fz_n[w], &dkf.fz_n[w], self.lstm_weight_force)),
            road_m: PerWheel::from_fn(|w| {
                mix(&lstm.road_m[w], &dkf.road_m[w], self.lstm_weight_road)
            }),
            extra,
        }
    }
}

impl Estimator for Fusion {
    fn label(&self) -> String {
        format!(
            "fusion of {} ({} force, {} road) and {}",
            self.lstm.label(),
            self.lstm_weight_force,
            self.lstm_weight_road,
            self.dkf.label()
        )
    }

    fn estimate(&mut self, run: &Table, source: &str) -> Result<Estimates> {
        let a = self.lstm.estimate(run, source)?;
        let b = self.dkf.estimate(run, source)?;
        Ok(self.combine(a, b))
    }
}
