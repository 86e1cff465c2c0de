//! Datasets: labelled runs from the plant (or imported logs), stored once as f32 sequences;
//! windows are (run, last sample) pairs into them, never copies.

pub mod config;
pub mod generate;
pub mod import;
pub mod store;

pub use config::{DataConfig, InputSet, Scenario, SplitMode};
pub use store::{Dataset, Normalization, RunData, Split, Window};

use crate::wheel::{Wheel, wheel_column};

/// Input columns of a named input set (CONVENTIONS.md).
pub fn input_names(set: InputSet) -> Vec<String> {
    let mut names: Vec<String> = [
        "meas_pitch_rate_dps",
        "meas_zs_dot_mps",
        "meas_zs_ddot_mps2",
        "meas_roll_acc_dps2",
        "meas_pitch_acc_dps2",
    ]
    .map(String::from)
    .to_vec();
    if set.has_wheels() {
        names.extend(Wheel::ALL.map(|w| wheel_column("meas_zu_ddot", w, "mps2")));
    }
    if set.has_speed() {
        names.push("meas_speed_mps".to_string());
    }
    names
}

/// The eight outputs: four normal forces then four road heights, wheel order.
pub fn output_names() -> Vec<String> {
    let mut names: Vec<String> = Wheel::ALL.map(|w| wheel_column("fz", w, "n")).to_vec();
    names.extend(Wheel::ALL.map(|w| wheel_column("road", w, "m")));
    names
}
