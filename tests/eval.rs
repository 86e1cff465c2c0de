//! Evaluation on short runs: tables, Eq. 35, the warp reference, bad configs.

use std::path::PathBuf;
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadsense-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn eval_writes_table6_with_every_estimator_wheel_and_quantity() {
    let dir = scratch("t6");
    let root = env!("CARGO_MANIFEST_DIR");
    std::fs::write(dir.join("sim.json"), format!(r#"{{"duration_s": 2.0, "speed_kmh": 60, "vehicle": "{root}/configs/vehicle/paper_sedan.json"}}"#)).unwrap();
    std::fs::write(
        dir.join("eval.json"),
        format!(
            r#"{{"scenario": "sim.json", "seeds": [1, 2, 3, 4, 5], "settle_s": 0.5,
               "estimators": [
                 {{"label": "paper", "kind": "dkf-ui", "config": "{root}/configs/dkfui/paper.json"}},
                 {{"label": "tuned, \"gyro-free\"", "kind": "dkf-ui", "config": "{root}/configs/dkfui/tuned.json"}},
                 {{"label": "lstm", "kind": "lstm", "checkpoint": "nowhere", "optional": true}}],
               "cases": [{{"name": "nominal"}}, {{"name": "heavy", "sprung_mass_scale": 1.15}}, {{"name": "noisy", "noise": "case1"}}]}}"#
        ),
    )
    .unwrap();
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_roadsense"))
        .args([
            "eval",
            "--config",
            dir.join("eval.json").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t6 = roadsense::io::Table::read_csv(&out.join("table6.csv"));
    // Text columns (estimator, quantity, wheel) make it a mixed CSV: read it as text.
    assert!(t6.is_err());
    let text = std::fs::read_to_string(out.join("table6.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "estimator,quantity,wheel,mrmse,mrmse_std,rmse,peak,mrmse_band,mrmse_band_std,unit"
    );
    // An RFC 4180 reader (the csv crate): the label with a comma and quotes is one field.
    let _ = lines;
    let rows: Vec<Vec<String>> = csv::Reader::from_reader(text.as_bytes())
        .records()
        .map(|r| r.unwrap().iter().map(str::to_string).collect())
        .collect();
    assert_eq!(
        rows.len(),
        2 * 2 * 4,
        "2 estimators × 2 quantities × 4 wheels (the missing LSTM is skipped)"
    );
    assert!(rows.iter().all(|r| r.len() == 10), "{rows:?}");
    assert!(rows.iter().any(|r| r[0] == "tuned, \"gyro-free\""));
    for r in &rows {
        let (mrmse, rmse, peak): (f64, f64, f64) = (
            r[3].parse().unwrap(),
            r[5].parse().unwrap(),
            r[6].parse().unwrap(),
        );
        assert!(mrmse > 0.0 && rmse > 0.0 && peak >= rmse, "{r:?}");
    }
    let md = std::fs::read_to_string(out.join("table6.md")).unwrap();
    for needle in [
        "Warp reference",
        "skipped lstm",
        "Relative error to nominal",
        "heavy",
        "913.19",
        "Seeds: [1, 2, 3, 4, 5]",
    ] {
        assert!(md.contains(needle), "report lacks {needle}");
    }
    // Every image the report links is there, one pair of time plots per case, and the
    // plots show at most the three default estimators (no `plot` marks in this config).
    let links: Vec<&str> = md
        .split("](")
        .skip(1)
        .filter_map(|rest| rest.split(')').next())
        .filter(|f| f.ends_with(".png"))
        .collect();
    assert!(links.len() >= 3 * 2 + 4, "{links:?}");
    for f in &links {
        assert!(out.join(f).exists(), "report links {f}, which is missing");
    }
    for case in ["nominal", "heavy", "noisy"] {
        assert!(
            links.contains(&format!("estimates_force_{case}.png").as_str()),
            "{links:?}"
        );
    }
    let cases = std::fs::read_to_string(out.join("cases.csv")).unwrap();
    let records: Vec<csv::StringRecord> = csv::Reader::from_reader(cases.as_bytes())
        .records()
        .map(Result::unwrap)
        .collect();
    assert_eq!(records.len(), 3 * 16);
    assert!(records.iter().all(|r| r.len() == 11));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_eval_with_fewer_than_five_seeds_is_refused() {
    let dir = scratch("seeds");
    std::fs::write(dir.join("eval.json"), r#"{"scenario": "x.json", "seeds": [1, 2], "estimators": [{"label": "d", "kind": "dkf-ui"}]}"#).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_roadsense"))
        .args([
            "eval",
            "--config",
            dir.join("eval.json").to_str().unwrap(),
            "--out",
            dir.join("o").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("seeds") && err.contains("eval.json"), "{err}");
    assert!(!dir.join("o").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn relative_error_is_eq_35() {
    assert!((roadsense::eval::metrics::relative_error_percent(110.0, 100.0) - 10.0).abs() < 1e-12);
    assert!((roadsense::eval::metrics::relative_error_percent(90.0, 100.0) + 10.0).abs() < 1e-12);
}

/// A fusion (`configs/fusion/wheels-fixed-load.json`) is the convex combination of its members' own
/// estimates, computed here from the members run alone (the LSTM with its load transfer from
/// the measured speed, as the config asks), forces and roads with the config's weights,
/// `w·LSTM + (1 − w)·DKF-UI`. A weight outside [0, 1] is refused by field.
#[test]
fn a_fusion_is_the_weighted_mean_of_its_members() {
    use roadsense::estimators::Estimator;
    use roadsense::estimators::dkf_ui::{DkfUi, DkfUiConfig};
    use roadsense::estimators::fusion::Fusion;
    use roadsense::estimators::lstm::{LstmMode, LstmRunner};
    use roadsense::sim::{self, SimConfig};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = SimConfig::load(&root.join("configs/sim/c60.json")).unwrap();
    config.seed = 41;
    config.duration_s = 3.0;
    let run = sim::simulate(&config, &sim::road_for(&config, None).unwrap()).unwrap();
    let mut fusion = Fusion::load(&root.join("configs/fusion/wheels-fixed-load.json")).unwrap();
    let fused = fusion.estimate(&run, "run").unwrap();
    let mut lstm = LstmRunner::load(
        &root.join("checkpoints/wheels"),
        roadsense::train::Backend::Flex,
        LstmMode::Streaming,
    )
    .unwrap();
    lstm.load_transfer = Some(
        roadsense::estimators::dkf_ui::LoadTransfer::with_default_lowpass(
            roadsense::vehicle::VehicleParams::paper_sedan(),
        ),
    );
    let a = lstm.estimate(&run, "run").unwrap();
    let mut dkf = DkfUi {
        config: DkfUiConfig::strongest(),
        vehicle: roadsense::vehicle::VehicleParams::paper_sedan(),
        noise: roadsense::sensors::NoiseCase::None,
        plant_is_linear: false,
    };
    let b = dkf.estimate(&run, "run").unwrap();
    let weights: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root.join("configs/fusion/wheels-fixed-load.json")).unwrap(),
    )
    .unwrap();
    let (wf, wr) = (
        weights["lstm_weight_force"].as_f64().unwrap(),
        weights["lstm_weight_road"].as_f64().unwrap(),
    );
    // With `lstm_weight_force_noisy` the force weight moves with the body accelerometer's
    // noise floor: the running mean of its squared second difference over 6, in units of
    // case 1's variance 0.06 m²/s⁴ (CONVENTIONS.md), clamped to [0, 1] — computed here from
    // that definition. On this clean run it is ≈ 4e-4, so the weight is the clean one to
    // 2e-4.
    let wn = weights["lstm_weight_force_noisy"].as_f64().unwrap_or(wf);
    let acc = run.get("meas_zs_ddot_mps2").unwrap();
    let mut sum = 0.0;
    let force_weight: Vec<f64> = (0..acc.len())
        .map(|k| {
            if k < 2 {
                return wf;
            }
            let d = acc[k] - 2.0 * acc[k - 1] + acc[k - 2];
            sum += d * d / 6.0;
            let level = (sum / (k - 1) as f64 / 0.06).clamp(0.0, 1.0);
            wf + (wn - wf) * level
        })
        .collect();
    assert!(
        force_weight.iter().all(|v| (v - wf).abs() < 1e-3),
        "a clean run keeps the clean weight"
    );
    for w in roadsense::wheel::Wheel::ALL {
        for k in (0..run.rows()).step_by(37) {
            let wk = force_weight[k];
            let want = wk * a.fz_n[w][k] + (1.0 - wk) * b.fz_n[w][k];
            assert!((fused.fz_n[w][k] - want).abs() < 1e-6, "force {w:?} {k}");
            let want = wr * a.road_m[w][k] + (1.0 - wr) * b.road_m[w][k];
            assert!((fused.road_m[w][k] - want).abs() < 1e-12, "road {w:?} {k}");
        }
    }
    // Below `dkf_force_below_kmh` (30 km/h in the config) the forces are the DKF-UI's alone:
    // the same run with its measured speed at 10 km/h.
    assert_eq!(weights["dkf_force_below_kmh"].as_f64(), Some(30.0));
    let mut slow = roadsense::io::Table::new();
    for name in run.names() {
        let column = run.get(name).unwrap();
        let column = if name == "meas_speed_mps" {
            vec![10.0 / 3.6; column.len()]
        } else {
            column.to_vec()
        };
        slow.push(name.clone(), column);
    }
    let fused = fusion.estimate(&slow, "slow run").unwrap();
    let b = dkf.estimate(&slow, "slow run").unwrap();
    for w in roadsense::wheel::Wheel::ALL {
        for k in (0..slow.rows()).step_by(37) {
            assert!(
                (fused.fz_n[w][k] - b.fz_n[w][k]).abs() < 1e-9,
                "slow force {w:?} {k}"
            );
        }
    }
    let dir = scratch("fusion");
    let bad = dir.join("bad.json");
    std::fs::write(
        &bad,
        r#"{"checkpoint": "x", "lstm_weight_force": 1.5, "lstm_weight_road": 0.3}"#,
    )
    .unwrap();
    let e = Fusion::load(&bad).err().unwrap().to_string();
    assert!(
        e.contains("bad.json") && e.contains("lstm_weight_force"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The speed expert's gate: shut at the first LSTM's training speed (also under the speed
/// signal's noise), open away from it and while accelerating, shut again below the expert's
/// training range; a bad gate field is refused by name.
#[test]
fn the_speed_gate_opens_only_away_from_the_training_speed() {
    use roadsense::estimators::fusion::{SpeedExpertConfig, SpeedGate};
    let c: SpeedExpertConfig = serde_json::from_str(r#"{"checkpoint": "x"}"#).unwrap();
    let gate = SpeedGate {
        config: c,
        lowpass_hz: 2.0,
    };
    let run_at = |kmh: &dyn Fn(f64) -> f64, noise: &str| {
        let mut t = roadsense::io::Table::new();
        let n = 9000;
        let ts: Vec<f64> = (0..n).map(|k| k as f64 / 1000.0).collect();
        let truth: Vec<f64> = ts.iter().map(|&s| kmh(s) / 3.6).collect();
        let variance = if noise == "case2" {
            4e-4 * 4.0 / 3.0
        } else {
            0.0
        };
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5);
        let v = roadsense::sensors::measure_speed(&truth, 1e-3, variance, &mut rng);
        t.push("t_s", ts);
        t.push("meas_speed_mps", v);
        gate.weights(&t, "run").unwrap()
    };
    for noise in ["none", "case2"] {
        let g = run_at(&|_| 60.0, noise);
        assert!(g.iter().all(|&w| w == 0.0), "{noise}: open at 60 km/h");
    }
    // 60 → 70 km/h over 1 s from t = 1 s: open while accelerating and at 70 km/h.
    let g = run_at(&|s| 60.0 + 10.0 * (s - 1.0).clamp(0.0, 1.0), "none");
    assert_eq!(g[900], 0.0);
    assert!(g[1500] > 0.99 && g[6000] > 0.99, "{} {}", g[1500], g[6000]);
    // 20 km/h is below the expert's 30 km/h: shut although far from 60.
    let g = run_at(&|_| 20.0, "none");
    assert!(g.iter().all(|&w| w == 0.0));
    let e = serde_json::from_str::<SpeedExpertConfig>(r#"{"checkpoint": "x", "hold": 1}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("hold"), "{e}");
}

/// The fusion's payload option gives both members the same sprung-mass estimate (one heave
/// balance), reported once per member in CONVENTIONS.md's columns.
#[test]
fn a_fusion_with_the_payload_option_carries_one_mass_estimate_in_both_members() {
    use roadsense::estimators::Estimator;
    use roadsense::estimators::fusion::Fusion;
    use roadsense::sim::{self, SimConfig};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = SimConfig::load(&root.join("configs/sim/c60.json")).unwrap();
    config.seed = 43;
    config.duration_s = 2.0;
    let run = sim::simulate(&config, &sim::road_for(&config, None).unwrap()).unwrap();
    let mut fusion = Fusion::load(&root.join("configs/fusion/wheels.json")).unwrap();
    let est = fusion.estimate(&run, "run").unwrap();
    let column = |name: &str| {
        est.extra
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.clone())
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let (lstm, dkf) = (
        column("est_sprung_mass_kg"),
        column("est_dkf_sprung_mass_kg"),
    );
    assert_eq!(lstm.len(), run.rows());
    assert_eq!(lstm, dkf);
    // The nominal car: the estimate stays near its 1370 kg.
    let last = *lstm.last().unwrap();
    assert!((last / 1370.0 - 1.0).abs() < 0.05, "{last} kg");
}

/// The fusion's sag threshold: refused without the payload option, and out of range, by field.
#[test]
fn a_fusion_refuses_a_sag_threshold_without_the_payload_or_out_of_range() {
    use roadsense::estimators::fusion::Fusion;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("roadsense-fusion-sag-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let checkpoint = root.join("checkpoints/wheels");
    for (payload, threshold, want) in [
        (false, 80.0, "applies only with \"payload\": true"),
        (true, -5.0, "must lie in [0, 1000] kg"),
    ] {
        let path = dir.join("fusion.json");
        let config = serde_json::json!({
            "checkpoint": checkpoint,
            "mode": "streaming",
            "lstm_weight_force": 0.7,
            "lstm_weight_road": 0.2,
            "payload": payload,
            "payload_sag_threshold_kg": threshold,
        });
        std::fs::write(&path, config.to_string()).unwrap();
        let e = Fusion::load(&path).err().expect("refused").to_string();
        assert!(
            e.contains("fusion.json: field payload_sag_threshold_kg") && e.contains(want),
            "{e}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The paper sensor set's fusion (`configs/fusion/paper.json`) needs no wheel accelerometer:
/// its DKF-UI has no share and is not run. Away from 60 km/h its estimates are the wheelbase
/// read-out's (`checkpoints/paper-speed`), at 60 km/h the `paper` LSTM's with the load transfer.
#[test]
fn the_paper_fusion_runs_on_the_paper_sensors_and_hands_over_away_from_60_kmh() {
    use roadsense::estimators::Estimator;
    use roadsense::estimators::fusion::Fusion;
    use roadsense::estimators::lstm::{LstmMode, LstmRunner};
    use roadsense::estimators::wheelbase::WheelbaseReadout;
    use roadsense::sim::{self, SimConfig};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let without_wheels = |speed_kmh: f64| {
        let mut config = SimConfig::load(&root.join("configs/sim/c60.json")).unwrap();
        config.seed = 43;
        config.duration_s = 3.0;
        config.speed_kmh = Some(speed_kmh);
        let run = sim::simulate(&config, &sim::road_for(&config, None).unwrap()).unwrap();
        let mut t = roadsense::io::Table::new();
        for name in run.names() {
            if !name.starts_with("meas_zu_ddot_") && name != "meas_zs_m" {
                t.push(name.clone(), run.get(name).unwrap().to_vec());
            }
        }
        t
    };
    let mut fusion = Fusion::load(&root.join("configs/fusion/paper.json")).unwrap();
    assert!(!fusion.runs_dkf_ui());
    let mut readout = WheelbaseReadout::load(&root.join("checkpoints/paper-speed")).unwrap();
    let fast = without_wheels(75.0);
    let fused = fusion.estimate(&fast, "run").unwrap();
    let alone = readout.estimate(&fast, "run").unwrap();
    for w in roadsense::wheel::Wheel::ALL {
        for k in (1000..fast.rows()).step_by(41) {
            assert!(
                (fused.fz_n[w][k] - alone.fz_n[w][k]).abs() < 1e-9,
                "force {w:?} {k}"
            );
            assert!(
                (fused.road_m[w][k] - alone.road_m[w][k]).abs() < 1e-12,
                "road {w:?} {k}"
            );
        }
    }
    let nominal = without_wheels(60.0);
    let fused = fusion.estimate(&nominal, "run").unwrap();
    let mut lstm = LstmRunner::load(
        &root.join("checkpoints/paper"),
        roadsense::train::Backend::Flex,
        LstmMode::Streaming,
    )
    .unwrap();
    lstm.load_transfer = Some(
        roadsense::estimators::dkf_ui::LoadTransfer::with_default_lowpass(
            roadsense::vehicle::VehicleParams::paper_sedan(),
        ),
    );
    let a = lstm.estimate(&nominal, "run").unwrap();
    for w in roadsense::wheel::Wheel::ALL {
        for k in (1500..nominal.rows()).step_by(41) {
            assert!(
                (fused.fz_n[w][k] - a.fz_n[w][k]).abs() < 1e-6,
                "force {w:?} {k}"
            );
        }
    }
}

/// With `speed_expert.lstm_weight_force_open` the LSTM share's force weight follows the gate:
/// the fusion's `lstm_weight_force` at the first LSTM's speed, the open weight where the expert
/// has taken over (75 km/h, the gate fully open), and the roads keep their one weight.
/// `lstm_weight_force_noisy`: the LSTM's force weight follows the body accelerometer's
/// measured noise floor, from `lstm_weight_force` on clean sensors to the noisy weight at noise
/// case 1's variance and above. The implied weight `(fused − dkf)/(lstm − dkf)` is read off
/// the members' own estimates: 0.3 on a clean run, 0.8 under case 2, and under a quarter of
/// case 1's variances 0.3 + 0.5 · 0.25 (the floor is linear in the variance: Var of the second
/// difference of white noise is 6σ², the running mean converges as 1/√n).
#[test]
fn a_fusion_moves_its_force_weight_with_the_measured_noise_floor() {
    use roadsense::estimators::Estimator;
    use roadsense::estimators::dkf_ui::{DkfUi, DkfUiConfig};
    use roadsense::estimators::fusion::Fusion;
    use roadsense::estimators::lstm::{LstmMode, LstmRunner};
    use roadsense::sim::{self, SimConfig};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = scratch("fusion-noisy");
    let config = dir.join("noisy.json");
    std::fs::write(
        &config,
        format!(
            r#"{{"checkpoint": "{}", "lstm_weight_force": 0.3, "lstm_weight_force_noisy": 0.8,
                "lstm_weight_road": 0.2}}"#,
            root.join("checkpoints/wheels").display()
        ),
    )
    .unwrap();
    let mut fusion = Fusion::load(&config).unwrap();
    let mut member = LstmRunner::load(
        &root.join("checkpoints/wheels"),
        roadsense::train::Backend::Flex,
        LstmMode::Streaming,
    )
    .unwrap();
    let mut dkf = DkfUi {
        config: DkfUiConfig::strongest(),
        vehicle: roadsense::vehicle::VehicleParams::paper_sedan(),
        noise: roadsense::sensors::NoiseCase::None,
        plant_is_linear: false,
    };
    for (scale, want, tol) in [
        (0.0, 0.3, 1e-3),
        (0.25, 0.425, 0.03),
        (4.0 / 3.0, 0.8, 1e-9),
    ] {
        let mut sim_config = SimConfig::load(&root.join("configs/sim/c60.json")).unwrap();
        sim_config.seed = 48;
        sim_config.duration_s = 2.0;
        sim_config.noise_scale = Some(scale);
        let run = sim::simulate(&sim_config, &sim::road_for(&sim_config, None).unwrap()).unwrap();
        let fused = fusion.estimate(&run, "run").unwrap();
        let a = member.estimate(&run, "run").unwrap();
        let b = dkf.estimate(&run, "run").unwrap();
        let mut checked = 0;
        for w in roadsense::wheel::Wheel::ALL {
            for k in (1000..run.rows()).step_by(13) {
                let gap = a.fz_n[w][k] - b.fz_n[w][k];
                if gap.abs() < 20.0 {
                    continue;
                }
                let implied = (fused.fz_n[w][k] - b.fz_n[w][k]) / gap;
                assert!(
                    (implied - want).abs() < tol,
                    "noise scale {scale}: weight {implied} at {w:?} {k}, want {want}"
                );
                checked += 1;
            }
        }
        assert!(
            checked > 50,
            "noise scale {scale}: {checked} samples checked"
        );
    }
    std::fs::write(
        &config,
        r#"{"checkpoint": "x", "lstm_weight_force": 0.3, "lstm_weight_force_noisy": 1.5,
            "lstm_weight_road": 0.2}"#,
    )
    .unwrap();
    let e = Fusion::load(&config).err().unwrap().to_string();
    assert!(
        e.contains("noisy.json") && e.contains("lstm_weight_force_noisy"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_fusion_gives_the_lstm_share_its_open_weight_where_the_speed_gate_is_open() {
    use roadsense::estimators::Estimator;
    use roadsense::estimators::dkf_ui::{DkfUi, DkfUiConfig};
    use roadsense::estimators::fusion::Fusion;
    use roadsense::estimators::lstm::{LstmMode, LstmRunner};
    use roadsense::sim::{self, SimConfig};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = scratch("fusion-open");
    let config = dir.join("open.json");
    std::fs::write(
        &config,
        format!(
            r#"{{"checkpoint": "{}", "lstm_weight_force": 0.7, "lstm_weight_road": 0.2,
                "speed_expert": {{"checkpoint": "{}", "speed_deadband_kmh": 8, "speed_ramp_kmh": 4,
                                  "lstm_weight_force_open": 0.25}}}}"#,
            root.join("checkpoints/wheels").display(),
            root.join("checkpoints/wheels-speed").display()
        ),
    )
    .unwrap();
    let mut fusion = Fusion::load(&config).unwrap();
    let mut dkf = DkfUi {
        config: DkfUiConfig::strongest(),
        vehicle: roadsense::vehicle::VehicleParams::paper_sedan(),
        noise: roadsense::sensors::NoiseCase::None,
        plant_is_linear: false,
    };
    for (kmh, checkpoint, wf) in [
        (60.0, "checkpoints/wheels", 0.7),
        (75.0, "checkpoints/wheels-speed", 0.25),
    ] {
        let mut sim_config = SimConfig::load(&root.join("configs/sim/c60.json")).unwrap();
        sim_config.seed = 47;
        sim_config.duration_s = 2.0;
        sim_config.speed_kmh = Some(kmh);
        let run = sim::simulate(&sim_config, &sim::road_for(&sim_config, None).unwrap()).unwrap();
        let fused = fusion.estimate(&run, "run").unwrap();
        let mut member = LstmRunner::load(
            &root.join(checkpoint),
            roadsense::train::Backend::Flex,
            LstmMode::Streaming,
        )
        .unwrap();
        let a = member.estimate(&run, "run").unwrap();
        let b = dkf.estimate(&run, "run").unwrap();
        for w in roadsense::wheel::Wheel::ALL {
            for k in (0..run.rows()).step_by(37) {
                let want = wf * a.fz_n[w][k] + (1.0 - wf) * b.fz_n[w][k];
                assert!(
                    (fused.fz_n[w][k] - want).abs() < 1e-6,
                    "{kmh} km/h force {w:?} {k}"
                );
                let want = 0.2 * a.road_m[w][k] + 0.8 * b.road_m[w][k];
                assert!(
                    (fused.road_m[w][k] - want).abs() < 1e-9,
                    "{kmh} km/h road {w:?} {k}"
                );
            }
        }
    }
    std::fs::write(
        &config,
        r#"{"checkpoint": "x", "lstm_weight_force": 0.7, "lstm_weight_road": 0.2,
            "speed_expert": {"checkpoint": "y", "lstm_weight_force_open": 1.5}}"#,
    )
    .unwrap();
    let e = Fusion::load(&config).err().unwrap().to_string();
    assert!(
        e.contains("open.json") && e.contains("lstm_weight_force_open"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
