//! The `roadsense` binary driven as a user would: outputs, determinism, bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn roadsense(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_roadsense"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadsense-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn help_lists_every_subcommand_and_usage_errors_exit_2() {
    let out = roadsense(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for cmd in [
        "road",
        "tire",
        "simulate",
        "dataset",
        "train",
        "infer",
        "eval",
        "search",
        "export",
        "reproduce",
        "bench",
    ] {
        assert!(text.contains(&format!("  {cmd} ")), "--help lacks {cmd}");
    }
    // A usage error (a required argument missing) exits 2 and names the argument.
    let out = roadsense(&["search", "--config", "x.json"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--out"), "{}", stderr(&out));
}

#[test]
fn simulate_writes_every_signal_deterministically_and_remakes_from_its_sidecar() {
    let dir = scratch("sim");
    let a = dir.join("a.csv");
    let b = dir.join("b.csv");
    for out in [&a, &b] {
        let o = roadsense(&[
            "simulate",
            "--config",
            "configs/sim/c60.json",
            "--out",
            s(out),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let bytes = std::fs::read(&a).unwrap();
    assert_eq!(
        bytes,
        std::fs::read(&b).unwrap(),
        "same config and seed, same bytes"
    );
    let table = roadsense::io::Table::read_csv(&a).unwrap();
    assert_eq!(table.rows(), 9001);
    let mut expected = vec!["t_s", "x_m", "v_mps", "ax_mps2"];
    let wheels = ["lf", "lr", "rf", "rr"];
    let per_wheel = |p: &str, u: &str| {
        wheels
            .iter()
            .map(|w| format!("{p}_{w}_{u}"))
            .collect::<Vec<_>>()
    };
    let mut names: Vec<String> = expected.drain(..).map(String::from).collect();
    names.extend(per_wheel("road", "m"));
    names.extend(per_wheel("fz", "n"));
    for n in [
        "zs_m",
        "zs_dot_mps",
        "zs_ddot_mps2",
        "roll_rad",
        "roll_rate_dps",
        "roll_acc_dps2",
        "pitch_rad",
        "pitch_rate_dps",
        "pitch_acc_dps2",
    ] {
        names.push(n.into());
    }
    names.extend(per_wheel("zu", "m"));
    names.extend(per_wheel("zu_ddot", "mps2"));
    for n in [
        "meas_zs_m",
        "meas_zs_dot_mps",
        "meas_zs_ddot_mps2",
        "meas_roll_rate_dps",
        "meas_roll_acc_dps2",
        "meas_pitch_rate_dps",
        "meas_pitch_acc_dps2",
    ] {
        names.push(n.into());
    }
    names.extend(per_wheel("meas_zu_ddot", "mps2"));
    names.push("meas_speed_mps".into());
    assert_eq!(table.names(), names.as_slice());
    // The sidecar holds the full config, the seed, version and revision; it makes the run again.
    let sidecar: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("a.json")).unwrap()).unwrap();
    assert_eq!(sidecar["seed"], 1);
    assert!(sidecar["git_revision"].is_string() && sidecar["roadsense_version"].is_string());
    assert_eq!(sidecar["config"]["vehicle"]["sprung_mass_kg"], 1370.0);
    let again = dir.join("again.csv");
    let o = roadsense(&[
        "simulate",
        "--config",
        s(&dir.join("a.json")),
        "--out",
        s(&again),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read(&again).unwrap(), bytes);
    // Another seed, another road.
    let c = dir.join("c.csv");
    let o = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/c60.json",
        "--seed",
        "2",
        "--out",
        s(&c),
    ]);
    assert!(o.status.success());
    assert_ne!(std::fs::read(&c).unwrap(), bytes);
    // Noise changes the measurements only.
    let n = dir.join("n.csv");
    let o = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/c60.json",
        "--noise",
        "case1",
        "--out",
        s(&n),
    ]);
    assert!(o.status.success());
    let noisy = roadsense::io::Table::read_csv(&n).unwrap();
    assert_eq!(noisy.get("fz_lf_n"), table.get("fz_lf_n"));
    assert_ne!(
        noisy.get("meas_zs_ddot_mps2"),
        table.get("meas_zs_ddot_mps2")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_road_file_from_road_drives_the_same_as_the_synthesised_road() {
    let dir = scratch("road");
    let road = dir.join("road.csv");
    let o = roadsense(&[
        "road",
        "--class",
        "C",
        "--length-m",
        "200",
        "--dx-m",
        "0.05",
        "--seed",
        "7",
        "--out",
        s(&road),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.join("road.json").exists());
    let profile = roadsense::road::RoadProfile::read_csv(&road).unwrap();
    assert_eq!(profile.len(), 4001);
    let run = dir.join("run.csv");
    let o = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/c60.json",
        "--road",
        s(&road),
        "--out",
        s(&run),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = roadsense::io::Table::read_csv(&run).unwrap();
    // At t = 0 the front-left wheel stands a wheelbase into the road.
    let z0 = t.get("road_lf_m").unwrap()[0];
    assert!((z0 - profile.height_m(roadsense::road::Track::Left, 2.78)).abs() < 1e-12);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn speed_profile_60_70_60_is_followed() {
    let dir = scratch("speed");
    let run = dir.join("run.csv");
    let o = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/speed_60_70_60.json",
        "--out",
        s(&run),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = roadsense::io::Table::read_csv(&run).unwrap();
    let v = t.get("v_mps").unwrap();
    // The nonlinear plant's speed controller follows the profile closely.
    assert!((v[500] - 60.0 / 3.6).abs() < 0.05, "{}", v[500]);
    assert!((v[4500] - 70.0 / 3.6).abs() < 0.05, "{}", v[4500]);
    assert!((v[8900] - 60.0 / 3.6).abs() < 0.05, "{}", v[8900]);
    let x = t.get("x_m").unwrap();
    // Distance = area under the speed profile.
    let expected = (60.0 * 1.0 + 65.0 * 1.0 + 70.0 * 5.0 + 65.0 * 1.0 + 60.0 * 1.0) / 3.6;
    assert!(
        (x[9000] - expected).abs() < 0.1,
        "{} vs {expected}",
        x[9000]
    );
    // The linear plant follows it exactly.
    let lin = dir.join("lin.csv");
    let o = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/speed_60_70_60.json",
        "--plant",
        "linear",
        "--out",
        s(&lin),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = roadsense::io::Table::read_csv(&lin).unwrap();
    assert!((t.get("v_mps").unwrap()[4500] - 70.0 / 3.6).abs() < 1e-9);
    assert!((t.get("x_m").unwrap()[9000] - expected).abs() < 1e-9);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Each bad input exits 1 with a message naming the file and field or line, writes nothing.
#[test]
fn bad_input_is_a_clear_error_and_writes_nothing() {
    let dir = scratch("bad");
    let out = dir.join("out.csv");
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let vehicle = std::fs::canonicalize("configs/vehicle/paper_sedan.json").unwrap();
    let base = |extra: &str| {
        format!(
            "{{\"speed_kmh\": 60, \"vehicle\": \"{}\"{extra}}}",
            vehicle.display()
        )
    };
    let good_road = roadsense::road::RoadConfig::default()
        .synthesize(200.0, 1)
        .unwrap()
        .to_table();
    let road_csv = |mutate: &dyn Fn(&mut Vec<String>)| {
        let text = String::from_utf8(good_road.to_csv_bytes()).unwrap();
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        mutate(&mut lines);
        lines.join("\n") + "\n"
    };
    let cases: Vec<(&str, Vec<String>, Vec<&str>)> = vec![
        (
            "missing config",
            vec!["--config".into(), s(&dir.join("nope.json")).into()],
            vec!["nope.json"],
        ),
        (
            "malformed json",
            vec![
                "--config".into(),
                s(&write("m.json", "{\"speed_kmh\": 60,\n  oops}")).into(),
            ],
            vec!["m.json", "line 2"],
        ),
        (
            "unknown field",
            vec![
                "--config".into(),
                s(&write("u.json", &base(", \"durration_s\": 9"))).into(),
            ],
            vec!["u.json", "durration_s"],
        ),
        (
            "negative duration",
            vec![
                "--config".into(),
                s(&write("d.json", &base(", \"duration_s\": -1"))).into(),
            ],
            vec!["d.json", "duration_s"],
        ),
        (
            "negative spacing",
            vec![
                "--config".into(),
                s(&write("x.json", &base(", \"road\": {\"dx_m\": -0.05}"))).into(),
            ],
            vec!["x.json", "dx_m"],
        ),
        (
            "negative mass",
            vec![
                "--config".into(),
                s(&write(
                    "v.json",
                    "{\"speed_kmh\": 60, \"vehicle\": \"car.json\"}",
                ))
                .into(),
            ],
            vec!["car.json", "sprung_mass_kg"],
        ),
        (
            "road wrong columns",
            road_args(&write("r1.csv", "x_m,z_m\n0,0\n1,0\n")),
            vec!["r1.csv", "x_m,z_left_m,z_right_m"],
        ),
        (
            "road non-monotonic",
            road_args(&write("r2.csv", &road_csv(&|l| l.swap(10, 11)))),
            vec!["r2.csv", "line 12", "increase"],
        ),
        (
            "road NaN",
            road_args(&write(
                "r3.csv",
                &road_csv(&|l| l[20] = "0.95,NaN,0".into()),
            )),
            vec!["r3.csv", "line 21", "z_left_m"],
        ),
        (
            "road too short",
            road_args(&write(
                "r4.csv",
                "x_m,z_left_m,z_right_m\n0,0,0\n0.05,0,0\n0.1,0,0\n",
            )),
            vec!["r4.csv", "needs"],
        ),
    ];
    let mut car: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&vehicle).unwrap()).unwrap();
    car["sprung_mass_kg"] = serde_json::json!(-1370.0);
    std::fs::write(dir.join("car.json"), car.to_string()).unwrap();
    for (what, args, needles) in cases {
        let mut full = vec!["simulate".to_string()];
        full.extend(args);
        if !full.contains(&"--config".to_string()) {
            full.extend(["--config".into(), "configs/sim/c60.json".into()]);
        }
        full.extend(["--out".into(), s(&out).into()]);
        let argv: Vec<&str> = full.iter().map(String::as_str).collect();
        let o = roadsense(&argv);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{what}: exit code, stderr {err}");
        for needle in needles {
            assert!(err.contains(needle), "{what}: `{needle}` not in: {err}");
        }
        assert!(!err.contains("panicked"), "{what}: {err}");
        assert!(!out.exists(), "{what}: output written");
        assert!(!dir.join("out.json").exists(), "{what}: sidecar written");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

fn road_args(path: &Path) -> Vec<String> {
    vec!["--road".into(), s(path).into()]
}

#[test]
fn a_bad_flag_value_is_a_usage_error() {
    let o = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/c60.json",
        "--noise",
        "loud",
        "--out",
        "/tmp/x.csv",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn tire_prints_one_json_object_and_rejects_bad_files() {
    let o = roadsense(&[
        "tire",
        "--tir",
        "configs/tires/sedan_245_40R18_pac2002.tir",
        "--fz-n",
        "4850",
        "--kappa",
        "0.05",
        "--alpha-rad",
        "0",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // Reference value (configs/tires/README.md): Fz 4850, κ 0.05 → Fx0 4311.91 N.
    assert!((v["fx_n"].as_f64().unwrap() - 4311.91).abs() < 0.006);
    assert!(v["fy_n"].is_number() && v["mz_nm"].is_number());
    let dir = scratch("tire");
    let sweep = dir.join("sweep.csv");
    let o = roadsense(&[
        "tire",
        "--tir",
        "configs/tires/mf52_235_85R16_example.tir",
        "--fz-n",
        "6000",
        "--sweep",
        s(&sweep),
    ]);
    assert!(o.status.success());
    assert_eq!(roadsense::io::Table::read_csv(&sweep).unwrap().rows(), 402);
    let good = std::fs::read_to_string("configs/tires/sedan_245_40R18_pac2002.tir").unwrap();
    let cases = [
        (
            "nosection.tir",
            good.replace("[VERTICAL]", "[VERTICALS]"),
            "missing section [VERTICAL]",
        ),
        (
            "number.tir",
            good.replace(
                "PDX1                     = 1.1739",
                "PDX1                     = 1,17",
            ),
            "PDX1",
        ),
        (
            "unit.tir",
            good.replace(
                "LENGTH                   ='meter'",
                "LENGTH                   ='inch'",
            ),
            "SI",
        ),
    ];
    for (name, text, needle) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let o = roadsense(&["tire", "--tir", s(&path), "--fz-n", "4000"]);
        assert_eq!(o.status.code(), Some(1), "{name}");
        let err = stderr(&o);
        assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
        assert!(o.stdout.is_empty());
    }
    // A non-number names its line.
    let err = stderr(&roadsense(&[
        "tire",
        "--tir",
        s(&dir.join("number.tir")),
        "--fz-n",
        "4000",
    ]));
    let line = good.lines().position(|l| l.starts_with("PDX1")).unwrap() + 1;
    assert!(err.contains(&format!("line {line}")), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bench_quick_writes_a_well_formed_file() {
    let dir = scratch("bench");
    let out = dir.join("B.md");
    std::fs::write(&out, "# notes kept\n\nhand-written text\n").unwrap();
    let o = roadsense(&["bench", "--quick", "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(
        text.starts_with("# notes kept\n\nhand-written text\n"),
        "hand-written notes are kept"
    );
    assert!(text.contains("nonlinear plant") && text.contains("| benchmark | median |"));
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("B.json")).unwrap()).unwrap();
    assert!(json["timings"].as_array().unwrap().len() >= 4);
    assert!(json["machine"]["cores"].as_u64().unwrap() >= 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn infer_dkf_ui_writes_one_estimate_per_input_row() {
    let dir = scratch("infer");
    let run = dir.join("run.csv");
    let o = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/c60.json",
        "--plant",
        "linear",
        "--noise",
        "case1",
        "--out",
        s(&run),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for config in [
        "configs/dkfui/paper.json",
        "configs/dkfui/tuned.json",
        "configs/dkfui/gyro.json",
    ] {
        let est = dir.join("est.csv");
        let o = roadsense(&[
            "infer",
            "--estimator",
            "dkf-ui",
            "--config",
            config,
            "--input",
            s(&run),
            "--out",
            s(&est),
        ]);
        assert!(o.status.success(), "{config}: {}", stderr(&o));
        let t = roadsense::io::Table::read_csv(&est).unwrap();
        assert_eq!(t.rows(), 9001);
        let mut names = vec!["t_s".to_string()];
        for p in ["est_fz", "est_road"] {
            for w in ["lf", "lr", "rf", "rr"] {
                names.push(format!("{p}_{w}_{}", if p == "est_fz" { "n" } else { "m" }));
            }
        }
        assert_eq!(t.names(), names.as_slice());
    }
    // A run without the wheel accelerometers cannot feed DKF-UI: a clear error, no output.
    let table = roadsense::io::Table::read_csv(&run).unwrap();
    let mut cut = roadsense::io::Table::new();
    for name in table
        .names()
        .iter()
        .filter(|n| !n.starts_with("meas_zu_ddot_lf"))
    {
        cut.push(name.clone(), table.get(name).unwrap().to_vec());
    }
    let cut_path = dir.join("cut.csv");
    std::fs::write(&cut_path, cut.to_csv_bytes()).unwrap();
    let est = dir.join("never.csv");
    let o = roadsense(&[
        "infer",
        "--estimator",
        "dkf-ui",
        "--input",
        s(&cut_path),
        "--out",
        s(&est),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("meas_zu_ddot_lf_mps2") && stderr(&o).contains("cut.csv"),
        "{}",
        stderr(&o)
    );
    assert!(!est.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
