//! The LSTM estimator on tiny data: determinism, resume = uninterrupted, inference modes.

use roadsense::dataset::{DataConfig, generate};
use roadsense::estimators::Estimator;
use roadsense::estimators::lstm::{LstmMode, LstmRunner};
use roadsense::train::{self, Backend, TrainConfig, TrainObserver};
use roadsense::wheel::{PerWheel, Wheel, wheel_column};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadsense-lstm-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn tiny_dataset(dir: &Path) -> PathBuf {
    tiny_dataset_with_stride(dir, 25)
}

/// Five 0.6 s runs, windows of 16 every `stride` samples (4: enough rows for linear fits).
fn tiny_dataset_with_stride(dir: &Path, stride: usize) -> PathBuf {
    let config: DataConfig = serde_json::from_value(serde_json::json!({
        "input_set": "paper", "window": 16, "stride": stride,
        "scenarios": [{"name": "c60", "runs": 5, "duration_s": 0.6, "speed_kmh": 60}],
        "validation_fraction": 0.2, "test_fraction": 0.2, "seed": 3
    }))
    .unwrap();
    let out = dir.join("ds");
    generate::generate(&config, &out, &|_, _| {}).unwrap();
    out
}

fn tiny_train(ds: &Path, ck: &Path, epochs: usize) -> TrainConfig {
    let c: TrainConfig = serde_json::from_value(serde_json::json!({
        "dataset": ds.display().to_string(), "checkpoint": ck.display().to_string(),
        "model": {"inputs": 5, "layers": 2, "hidden": 6, "dropout": 0.2},
        "max_epochs": epochs, "initial_learning_rate": 0.01, "learning_rate_drop_period_epochs": 2,
        "learning_rate_drop_factor": 0.5, "mini_batch_size": 16, "seed": 11
    }))
    .unwrap();
    c.validate("tiny").unwrap();
    c
}

struct Quiet;
impl TrainObserver for Quiet {}

/// Stops (as Ctrl-C would) after `after` epochs.
struct StopAfter {
    after: usize,
    seen: AtomicUsize,
}
impl TrainObserver for StopAfter {
    fn epoch(&self, _: &train::EpochLog) {
        self.seen.fetch_add(1, Ordering::SeqCst);
    }
    fn should_stop(&self) -> bool {
        self.seen.load(Ordering::SeqCst) >= self.after
    }
}

/// Two trainings side by side in one process give the bytes each gives alone: the weights'
/// initialisation and the dropout masks come from each model's own generator seeded from its
/// config, not from burn's process-wide one (which a parallel training would reseed and
/// draw from in between). Two seeds, so a shared stream would show.
#[test]
fn trainings_side_by_side_in_one_process_give_the_bytes_each_gives_alone() {
    let dir = scratch("side-by-side");
    let ds = tiny_dataset(&dir);
    let config = |name: &str, seed: u64| {
        let mut c = tiny_train(&ds, &dir.join(name), 2);
        c.seed = seed;
        c
    };
    let run = |name: &str, seed: u64| {
        train::train(
            &config(name, seed),
            Path::new("t.json"),
            false,
            None,
            &Quiet,
        )
        .unwrap();
        std::fs::read(dir.join(name).join("best.bpk")).unwrap()
    };
    let (alone_1, alone_2) = (run("alone-1", 1), run("alone-2", 2));
    let (together_1, together_2) = std::thread::scope(|s| {
        let one = s.spawn(|| run("together-1", 1));
        let two = s.spawn(|| run("together-2", 2));
        (one.join().unwrap(), two.join().unwrap())
    });
    assert_ne!(alone_1, alone_2, "the seeds give different weights");
    assert_eq!(together_1, alone_1, "seed 1 beside seed 2");
    assert_eq!(together_2, alone_2, "seed 2 beside seed 1");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn training_is_deterministic_and_resume_ends_with_the_same_weights() {
    let dir = scratch("resume");
    let ds = tiny_dataset(&dir);
    let (a, b, c) = (dir.join("a"), dir.join("b"), dir.join("c"));
    let logs_a = train::train(
        &tiny_train(&ds, &a, 3),
        Path::new("a.json"),
        false,
        None,
        &Quiet,
    )
    .unwrap();
    train::train(
        &tiny_train(&ds, &b, 3),
        Path::new("b.json"),
        false,
        None,
        &Quiet,
    )
    .unwrap();
    assert_eq!(logs_a.len(), 3);
    assert!(
        logs_a
            .iter()
            .all(|l| l.train_loss.is_finite() && l.validation_loss.is_finite())
    );
    assert_eq!(
        logs_a[2].learning_rate, 0.005,
        "step decay: 0.01 × 0.5 after 2 epochs"
    );
    // The weight files themselves are the same bytes (parameter ids are numbered in module
    // order, not drawn from burn's process-wide generator).
    for f in ["best.bpk", "last-00003.bpk"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}: same config and seed, same bytes"
        );
    }
    let weights = |d: &Path, f: &str| {
        let ck = roadsense::train::checkpoint::Checkpoint::read(d).unwrap();
        let device = burn::prelude::Device::flex();
        let model = ck.model.init(&device);
        let model = if f == "best" {
            ck.load_model_best(model).unwrap()
        } else {
            ck.load_model_last(model).unwrap()
        };
        model.pytorch_weights()
    };
    let same =
        |x: Vec<roadsense::model::NamedWeight>, y: Vec<roadsense::model::NamedWeight>| x == y;
    assert!(
        same(weights(&a, "last"), weights(&b, "last")),
        "same config and seed, same weights"
    );
    // Interrupted after one epoch, then resumed.
    let stop = StopAfter {
        after: 1,
        seen: AtomicUsize::new(0),
    };
    let part = train::train(
        &tiny_train(&ds, &c, 3),
        Path::new("c.json"),
        false,
        None,
        &stop,
    )
    .unwrap();
    assert_eq!(part.len(), 1);
    assert!(c.join("last-00001.bpk").exists() && !c.join("last-00003.bpk").exists());
    let rest = train::train(
        &tiny_train(&ds, &c, 3),
        Path::new("c.json"),
        true,
        None,
        &Quiet,
    )
    .unwrap();
    assert_eq!(rest.len(), 3);
    assert!(
        same(weights(&a, "last"), weights(&c, "last")),
        "resumed run ends with the same weights"
    );
    assert!(same(weights(&a, "best"), weights(&c, "best")));
    // The thread count does not change the weights either (the fused kernel splits a batch
    // into a fixed number of chunks): trial k of a search is the same on any machine.
    for threads in [1, 3] {
        let d = dir.join(format!("threads-{threads}"));
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                train::train(
                    &tiny_train(&ds, &d, 3),
                    Path::new("d.json"),
                    false,
                    None,
                    &Quiet,
                )
            })
            .unwrap();
        assert!(
            same(weights(&a, "last"), weights(&d, "last")),
            "{threads} threads: other weights"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn streaming_and_window_inference_agree_before_the_first_full_window() {
    let dir = scratch("infer");
    let ds = tiny_dataset(&dir);
    let ck = dir.join("ck");
    train::train(
        &tiny_train(&ds, &ck, 1),
        Path::new("t.json"),
        false,
        None,
        &Quiet,
    )
    .unwrap();
    let config: roadsense::sim::SimConfig =
        serde_json::from_str(r#"{"speed_kmh": 60, "duration_s": 0.3, "seed": 99}"#).unwrap();
    config.validate("t").unwrap();
    let road = roadsense::sim::road_for(&config, None).unwrap();
    let run = roadsense::sim::simulate(&config, &road).unwrap();
    let mut window = LstmRunner::load(&ck, Backend::Flex, LstmMode::Window).unwrap();
    let mut stream = LstmRunner::load(&ck, Backend::Flex, LstmMode::Streaming).unwrap();
    let (w, s) = (
        window.estimate(&run, "run").unwrap(),
        stream.estimate(&run, "run").unwrap(),
    );
    assert_eq!(w.fz_n[Wheel::Lf].len(), run.rows());
    assert_eq!(s.road_m[Wheel::Rr].len(), run.rows());
    // Both start from a zero state: until the window is full they have seen the same samples.
    // To f32 rounding (measured 2.4e-5 N at ≈ 4 kN; the tolerance is 1e-6 of the force).
    for k in 0..15 {
        for wh in Wheel::ALL {
            assert!(
                (w.fz_n[wh][k] - s.fz_n[wh][k]).abs() < 1e-6 * w.fz_n[wh][k].abs().max(1e3),
                "k {k}: {} vs {}",
                w.fz_n[wh][k],
                s.fz_n[wh][k]
            );
        }
    }
    // A run without the checkpoint's inputs is refused by name.
    let mut cut = roadsense::io::Table::new();
    for name in run.names().iter().filter(|n| *n != "meas_zs_dot_mps") {
        cut.push(name.clone(), run.get(name).unwrap().to_vec());
    }
    let err = window.estimate(&cut, "cut.csv").err().unwrap().to_string();
    assert!(
        err.contains("meas_zs_dot_mps") && err.contains("cut.csv"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The seven export cases: (linear skip, memory front-end, FIR read-out, start-up gains,
/// noise levels, a warm-started front-end input).
const EXPORT_CASES: [(bool, bool, bool, bool, bool, bool); 7] = [
    (false, false, false, false, false, false),
    (true, false, false, false, false, false),
    (true, true, false, false, false, false),
    (false, true, true, false, false, false),
    (false, false, true, true, false, false),
    (false, false, true, true, true, false),
    (true, true, false, false, false, true),
];

/// The tiny train config of export case `case_no`.
fn export_case_config(case_no: usize, ds: &Path, ck: &Path) -> TrainConfig {
    let (linear_skip, memory, fir, startup, noise, warm) = EXPORT_CASES[case_no];
    let mut config = tiny_train(ds, ck, 1);
    config.model.linear_skip = linear_skip;
    if memory {
        config.model.memory = serde_json::from_str(
            r#"{"delays_s": [0.003], "laguerre": [{"time_constant_s": 0.004, "order": 2},
                {"time_constant_s": 0.01, "order": 3}]}"#,
        )
        .unwrap();
        if warm {
            config.model.memory.warm_start = vec!["meas_zs_dot_mps".to_string()];
        }
    }
    if fir {
        // History reaching past the start of the 16-sample sequences (zeros there).
        let mut f: roadsense::model::fir::FirConfig = serde_json::from_str(
            r#"{"taps": [{"every_samples": 1, "until_samples": 1}, {"every_samples": 19, "until_samples": 20}],
                "blocks": {"length_samples": 5, "count": 4}}"#,
        )
        .unwrap();
        // With start-up gains the 16-sample sequences end in the middle band (ages 12 to
        // 39), so the check must pick it out of three.
        if startup {
            f.startup = Some(
                serde_json::from_str(r#"{"edges_samples": [12, 40], "fit_every_samples": 1}"#)
                    .unwrap(),
            );
        }
        // Noise levels: the sequences' measured level (after their 16 samples) falls
        // between two of them, so the check must blend.
        if noise {
            f.noise = Some(roadsense::model::fir::NoiseLevels {
                levels: vec![0.0, 1000.0, 10000.0],
            });
        }
        config.model.fir = Some(f);
    }
    config
}

/// Three fixed normalised sequences of 16 samples of the 5 inputs (batch, time, inputs).
fn export_inputs() -> Vec<Vec<Vec<f32>>> {
    let (b, t, f) = (3, 16, 5);
    let x: Vec<f32> = (0..b * t * f)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect();
    (0..b)
        .map(|i| {
            (0..t)
                .map(|s| x[(i * t + s) * f..(i * t + s + 1) * f].to_vec())
                .collect()
        })
        .collect()
}

/// roadsense's normalised outputs at the last step of each sequence, each from zero history.
fn roadsense_outputs(ck: &Path, inputs: &[Vec<Vec<f32>>]) -> Vec<Vec<f32>> {
    use burn::module::Module;
    let device = burn::prelude::Device::flex();
    let c = roadsense::train::checkpoint::Checkpoint::read(ck).unwrap();
    let model = c.load_model_best(c.model.init(&device)).unwrap().valid();
    let (b, t, f) = (inputs.len(), inputs[0].len(), inputs[0][0].len());
    let m = &c.meta;
    // Through the front-end (when the model has one).
    let lstm_in: Vec<f32> = inputs
        .iter()
        .flat_map(|seq| {
            let flat: Vec<f32> = seq.iter().flatten().copied().collect();
            roadsense::model::memory::FrontEnd::new(
                &m.model.memory,
                f,
                m.sample_rate_hz,
                &m.normalization.memory_mean,
                &m.normalization.memory_std,
            )
            .warm_started(m.model.memory.warm_mask(&m.input_names, "test").unwrap())
            .run(&flat)
        })
        .collect();
    // The FIR read-out's history features at each sequence's last sample.
    let extra = model.fir_layout.as_ref().map(|layout| {
        let mut all = Vec::new();
        for seq in inputs {
            let mut history = roadsense::model::fir::FirStream::new(layout);
            let mut meter = layout.meter();
            let mut row = vec![0.0f32; layout.width()];
            let mut level = 0.0;
            for s in seq {
                history.step(s, &mut row[..layout.extra()]);
                if layout.adaptive() {
                    level = meter.step(s);
                }
            }
            if layout.adaptive() {
                assert!(
                    level > 1000.0 && level < 10000.0,
                    "level {level}: no blend to check"
                );
            }
            layout.write_selector(t - 1, level, &mut row[layout.extra()..]);
            all.extend_from_slice(&row);
        }
        burn::Tensor::from_data(
            burn::tensor::TensorData::new(all, [b, layout.width()]),
            &device,
        )
    });
    let y = model.forward_with(
        burn::Tensor::from_data(
            burn::tensor::TensorData::new(lstm_in, [b, t, m.model.lstm_inputs()]),
            &device,
        ),
        extra,
    );
    let y: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
    y.chunks(8).map(|c| c.to_vec()).collect()
}

/// Whether `python3` with NumPy is on this machine (the live check needs it).
fn numpy_available() -> bool {
    std::process::Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Run scripts/check_export.py (the independent NumPy implementation) on a model and a case;
/// with `write`, it also writes its own outputs there.
fn check_with_numpy(model: &Path, case: &Path, write: Option<&Path>) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_export.py");
    let mut cmd = std::process::Command::new("python3");
    cmd.arg(&script).arg(model).arg(case);
    if let Some(w) = write {
        cmd.arg("--write").arg(w);
    }
    let o = cmd.output().expect("python3 runs");
    assert!(
        o.status.success(),
        "NumPy disagrees: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/export")
}

/// `export` checked live by an independent NumPy implementation (scripts/check_export.py):
/// plain, with the linear skip path, with the memory front-end, with the FIR read-out, with
/// start-up gains and with noise levels. Where NumPy is missing this test says so and passes; the committed
/// golden files (next test) check the export there. `scripts/make_export_golden.sh` runs
/// this test with ROADSENSE_WRITE_EXPORT_GOLDEN=1 to write those files anew.
#[test]
fn exported_weights_reproduce_the_outputs_in_an_independent_implementation() {
    let write_golden = std::env::var_os("ROADSENSE_WRITE_EXPORT_GOLDEN").is_some();
    if !numpy_available() {
        assert!(!write_golden, "writing the golden files needs NumPy");
        eprintln!(
            "NumPy not found: the live export check is skipped; the committed golden files check the export"
        );
        return;
    }
    let dir = scratch("export");
    let ds = tiny_dataset(&dir);
    let inputs = export_inputs();
    for case_no in 0..EXPORT_CASES.len() {
        let ck = dir.join(format!("ck-{case_no}"));
        let config = export_case_config(case_no, &ds, &ck);
        train::train(&config, Path::new("t.json"), false, None, &Quiet).unwrap();
        let (bytes, meta) = roadsense::train::export::export(&ck).unwrap();
        assert_eq!(meta.input_names.len(), 5);
        assert_eq!(
            meta.format_version,
            roadsense::train::export::FORMAT_VERSION
        );
        let model_path = dir.join(format!("model-{case_no}.safetensors"));
        std::fs::write(&model_path, &bytes).unwrap();
        let outputs = roadsense_outputs(&ck, &inputs);
        let case = dir.join(format!("case-{case_no}.json"));
        std::fs::write(
            &case,
            serde_json::json!({"inputs": inputs, "outputs": outputs}).to_string(),
        )
        .unwrap();
        if write_golden {
            let g = golden_dir().join(format!("case-{case_no}"));
            let _ = std::fs::remove_dir_all(&g);
            std::fs::create_dir_all(g.join("checkpoint")).unwrap();
            for f in ["checkpoint.json", "state.json", "best.bpk"] {
                std::fs::copy(ck.join(f), g.join("checkpoint").join(f)).unwrap();
            }
            std::fs::write(g.join("model.safetensors"), &bytes).unwrap();
            std::fs::copy(&case, g.join("case.json")).unwrap();
            check_with_numpy(&model_path, &case, Some(&g.join("numpy.json")));
        } else {
            check_with_numpy(&model_path, &case, None);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The tensors of a safetensors file by name: (shape, little-endian bytes).
fn tensors_of(bytes: &[u8]) -> std::collections::BTreeMap<String, (Vec<usize>, Vec<u8>)> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(n, v)| (n, (v.shape().to_vec(), v.data().to_vec())))
        .collect()
}

/// The export checked against golden outputs of the independent NumPy implementation
/// (tests/data/export/case-K/numpy.json, written by scripts/check_export.py from the
/// committed model.safetensors), with or without NumPy on this machine: the committed
/// checkpoint exports to the same tensors bit for bit and the same metadata (but for the
/// revision that wrote it), and roadsense's outputs on the committed inputs agree with
/// NumPy's to 1e-5 (absolute, or relative above 1), the script's own tolerance.
#[test]
fn export_agrees_with_the_committed_numpy_golden_files() {
    let inputs = export_inputs();
    for case_no in 0..EXPORT_CASES.len() {
        let g = golden_dir().join(format!("case-{case_no}"));
        let ck = g.join("checkpoint");
        let (bytes, _) = roadsense::train::export::export(&ck).unwrap();
        let committed = std::fs::read(g.join("model.safetensors")).unwrap();
        assert_eq!(
            tensors_of(&bytes),
            tensors_of(&committed),
            "case {case_no}: exported tensors differ from the golden model"
        );
        let meta = |b: &[u8]| -> serde_json::Value {
            let (_, m) = safetensors::SafeTensors::read_metadata(b).unwrap();
            let text = &m.metadata().as_ref().unwrap()["roadsense"];
            let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
            v["source_revision"] = serde_json::Value::Null;
            v["roadsense_version"] = serde_json::Value::Null;
            v
        };
        assert_eq!(meta(&bytes), meta(&committed), "case {case_no}: metadata");
        let numpy: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(g.join("numpy.json")).unwrap()).unwrap();
        let numpy: Vec<Vec<f64>> = serde_json::from_value(numpy["outputs"].clone()).unwrap();
        let ours = roadsense_outputs(&ck, &inputs);
        assert_eq!(ours.len(), numpy.len());
        for (a, b) in ours.iter().flatten().zip(numpy.iter().flatten()) {
            let err = (*a as f64 - b).abs() / b.abs().max(1.0);
            assert!(err < 1e-5, "case {case_no}: roadsense {a} vs NumPy {b}");
        }
    }
}

/// Sequence training (truncated BPTT over whole runs): deterministic, learns (validation
/// loss falls below the untrained model's), refuses window-mode inference and streams.
#[test]
fn sequence_training_learns_and_streams() {
    let dir = scratch("sequence");
    let ds = tiny_dataset(&dir);
    let mut config = tiny_train(&ds, &dir.join("ck"), 6);
    config.training_mode = train::TrainingMode::Sequence;
    config.sequence_segment_samples = 200;
    config.mini_batch_size = 3;
    config.validate("tiny sequence").unwrap();
    let logs = train::train(&config, Path::new("tiny.json"), false, None, &Quiet).unwrap();
    assert_eq!(logs.len(), 6);
    let mut again = config.clone();
    again.checkpoint = dir.join("ck2").display().to_string();
    let logs2 = train::train(&again, Path::new("tiny.json"), false, None, &Quiet).unwrap();
    assert_eq!(
        logs.iter().map(|l| l.validation_loss).collect::<Vec<_>>(),
        logs2.iter().map(|l| l.validation_loss).collect::<Vec<_>>(),
        "same config and seed, same losses"
    );
    let first = logs[0].validation_loss;
    let best = logs
        .iter()
        .map(|l| l.validation_loss)
        .fold(f64::INFINITY, f64::min);
    assert!(best < first, "validation loss never improved: {logs:?}");
    let ck = dir.join("ck");
    let err = LstmRunner::load(&ck, Backend::Flex, LstmMode::Window)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("streaming"), "{err}");
    let mut runner = LstmRunner::load(&ck, Backend::Flex, LstmMode::Streaming).unwrap();
    let sim: roadsense::sim::SimConfig =
        serde_json::from_str(r#"{"speed_kmh": 60, "duration_s": 0.3, "seed": 99}"#).unwrap();
    sim.validate("t").unwrap();
    let road = roadsense::sim::road_for(&sim, None).unwrap();
    let run = roadsense::sim::simulate(&sim, &road).unwrap();
    let est = runner.estimate(&run, "sample run").unwrap();
    assert_eq!(est.fz_n[Wheel::Lf].len(), run.rows());
    assert!(est.fz_n.values().flatten().all(|v| v.is_finite()));
}

/// The memory front-end (delays and Laguerre banks before the LSTM): trains deterministically,
/// stores the statistics of its extra channels in the checkpoint, runs in both inference
/// modes (which agree until the first window is full), and a checkpoint whose statistics do
/// not fit its front-end is refused by field.
#[test]
fn memory_front_end_trains_infers_and_checks_its_statistics() {
    let dir = scratch("memory");
    let ds = tiny_dataset(&dir);
    let ck = dir.join("ck");
    let mut config = tiny_train(&ds, &ck, 3);
    config.model.memory = serde_json::from_str(
        r#"{"delays_s": [0.004], "laguerre": [{"time_constant_s": 0.02, "order": 3}]}"#,
    )
    .unwrap();
    config.validate("tiny memory").unwrap();
    let logs = train::train(&config, Path::new("tiny.json"), false, None, &Quiet).unwrap();
    let mut again = config.clone();
    again.checkpoint = dir.join("ck2").display().to_string();
    let logs2 = train::train(&again, Path::new("tiny.json"), false, None, &Quiet).unwrap();
    assert_eq!(
        logs.iter().map(|l| l.validation_loss).collect::<Vec<_>>(),
        logs2.iter().map(|l| l.validation_loss).collect::<Vec<_>>()
    );
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ck.join("checkpoint.json")).unwrap()).unwrap();
    // 5 inputs × (1 delay + 3 Laguerre functions) extra channels; the inputs keep their names.
    assert_eq!(
        meta["normalization"]["memory_mean"]
            .as_array()
            .unwrap()
            .len(),
        20
    );
    assert_eq!(meta["input_names"].as_array().unwrap().len(), 5);
    let sim: roadsense::sim::SimConfig =
        serde_json::from_str(r#"{"speed_kmh": 60, "duration_s": 0.3, "seed": 99}"#).unwrap();
    sim.validate("t").unwrap();
    let road = roadsense::sim::road_for(&sim, None).unwrap();
    let run = roadsense::sim::simulate(&sim, &road).unwrap();
    let w = LstmRunner::load(&ck, Backend::Flex, LstmMode::Window)
        .unwrap()
        .estimate(&run, "run")
        .unwrap();
    let s = LstmRunner::load(&ck, Backend::Flex, LstmMode::Streaming)
        .unwrap()
        .estimate(&run, "run")
        .unwrap();
    // To f32 rounding (measured 1.9e-10 m).
    for k in 0..15 {
        assert!(
            (w.road_m[Wheel::Lr][k] - s.road_m[Wheel::Lr][k]).abs()
                < 1e-8 + 1e-6 * w.road_m[Wheel::Lr][k].abs(),
            "k {k}: {} vs {}",
            w.road_m[Wheel::Lr][k],
            s.road_m[Wheel::Lr][k]
        );
    }
    assert!(w.fz_n.values().flatten().all(|v| v.is_finite()));
    // An edit is caught by the checksum of checkpoint.json first; without sums (a
    // checkpoint written before them) the statistics' length is checked by field.
    let state_path = ck.join("state.json");
    let mut state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&state_path).unwrap()).unwrap();
    state.as_object_mut().unwrap().remove("checksums");
    std::fs::write(&state_path, serde_json::to_vec(&state).unwrap()).unwrap();
    let mut bad = meta.clone();
    bad["normalization"]["memory_std"] = serde_json::json!([1.0, 2.0]);
    std::fs::write(
        ck.join("checkpoint.json"),
        serde_json::to_vec(&bad).unwrap(),
    )
    .unwrap();
    let err = LstmRunner::load(&ck, Backend::Flex, LstmMode::Window)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("memory_std") && err.contains("checkpoint.json"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `skip_init: least_squares` starts the skip path at the ridge fit: with the learning rate
/// too small to move anything, the first epoch's validation loss is well below a random
/// start's (the reference: the same model, seed and data with `random`). Without a skip
/// path the option is refused, naming the field.
#[test]
fn least_squares_skip_start_beats_a_random_start() {
    let dir = scratch("skip-init");
    let ds = tiny_dataset_with_stride(&dir, 4);
    let run = |name: &str, init: &str| {
        let mut c = tiny_train(&ds, &dir.join(name), 1);
        c.initial_learning_rate = 1e-9;
        c.model.linear_skip = true;
        c.skip_init = serde_json::from_value(serde_json::json!(init)).unwrap();
        c.validate("tiny").unwrap();
        train::train(&c, Path::new("c.json"), false, None, &Quiet).unwrap()[0].validation_loss
    };
    let (random, fitted) = (run("random", "random"), run("fitted", "least_squares"));
    assert!(
        fitted < 0.75 * random,
        "least squares {fitted} vs random {random}"
    );
    let mut c = tiny_train(&ds, &dir.join("x"), 1);
    c.skip_init = train::SkipInit::LeastSquares;
    let err = c.validate("cfg.json").unwrap_err().to_string();
    assert!(
        err.contains("skip_init") && err.contains("linear_skip"),
        "{err}"
    );
}

/// The FIR read-out (`model.fir`): training starts from its ridge fit (with the learning rate
/// too small to move anything, the first validation loss is well below the plain model's —
/// the reference: the same model, seed and data without it), its weights stay fixed while
/// the LSTM trains (one epoch and three end with the same read-out), window and streaming
/// inference agree while both have seen the same samples, and the options it cannot run
/// with are refused by field.
#[test]
fn fir_readout_starts_at_its_fit_stays_fixed_and_streams() {
    let dir = scratch("fir");
    let ds = tiny_dataset_with_stride(&dir, 4);
    let fir: roadsense::model::fir::FirConfig = serde_json::from_str(
        r#"{"taps": [{"every_samples": 1, "until_samples": 4}, {"every_samples": 4, "until_samples": 40}],
            "blocks": {"length_samples": 20, "count": 5}}"#,
    )
    .unwrap();
    let run = |name: &str, with_fir: bool, lr: f64, epochs: usize| {
        let mut c = tiny_train(&ds, &dir.join(name), epochs);
        c.initial_learning_rate = lr;
        if with_fir {
            c.model.fir = Some(fir.clone());
        }
        c.validate("tiny").unwrap();
        train::train(&c, Path::new("c.json"), false, None, &Quiet).unwrap()[0].validation_loss
    };
    let (plain, fitted) = (run("plain", false, 1e-9, 1), run("fitted", true, 1e-9, 1));
    assert!(fitted < 0.75 * plain, "FIR start {fitted} vs plain {plain}");
    run("one", true, 0.01, 1);
    run("three", true, 0.01, 3);
    // A checkpoint's last weights, and a 2-D weight's values.
    let load = |name: &str| {
        let ck = roadsense::train::checkpoint::Checkpoint::read(&dir.join(name)).unwrap();
        let device = burn::prelude::Device::flex();
        ck.load_model_last(ck.model.init(&device)).unwrap()
    };
    let values = |t: burn::Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    let weights = |name: &str| {
        let m = load(name);
        (
            values(m.fir.as_ref().unwrap().weight.val()),
            values(m.head.weight.val()),
        )
    };
    let ((fir_1, head_1), (fir_3, head_3)) = (weights("one"), weights("three"));
    assert_eq!(fir_1, fir_3, "the read-out moved in training");
    assert!(fir_1.iter().any(|v| *v != 0.0));
    assert_ne!(head_1, head_3, "the LSTM did not train");
    // Fine-tuning on other runs (another seed): `--init-from` keeps the loaded read-out,
    // unless `refit_fir_on_init_from`, which fits it again on the new training data.
    let other: DataConfig = serde_json::from_value(serde_json::json!({
        "input_set": "paper", "window": 16, "stride": 4,
        "scenarios": [{"name": "c60", "runs": 5, "duration_s": 0.6, "speed_kmh": 60}],
        "validation_fraction": 0.2, "test_fraction": 0.2, "seed": 4
    }))
    .unwrap();
    let other_ds = dir.join("ds-other");
    generate::generate(&other, &other_ds, &|_, _| {}).unwrap();
    // One epoch at a negligible rate on the other runs from checkpoint "one", with read-out
    // `readout`.
    let init_from_one = |name: &str, readout: &roadsense::model::fir::FirConfig, refit: bool| {
        let mut c = tiny_train(&other_ds, &dir.join(name), 1);
        c.initial_learning_rate = 1e-9;
        c.model.fir = Some(readout.clone());
        c.refit_fir_on_init_from = refit;
        c.validate("tiny").unwrap();
        train::train(
            &c,
            Path::new("c.json"),
            false,
            Some(&dir.join("one")),
            &Quiet,
        )
    };
    let fine_tune = |name: &str, refit: bool| {
        init_from_one(name, &fir, refit).unwrap();
        weights(name).0
    };
    assert_eq!(
        fine_tune("ft-keep", false),
        fir_1,
        "the loaded read-out was not kept"
    );
    // The fine-tuned checkpoint says what it started from.
    let meta = roadsense::train::checkpoint::Checkpoint::read(&dir.join("ft-keep"))
        .unwrap()
        .meta;
    let origin = meta.initialised_from.expect("initialised_from recorded");
    assert_eq!(
        Path::new(&origin.train.checkpoint),
        dir.join("one"),
        "the wrong origin"
    );
    assert!(origin.initialised_from.is_none());
    assert_ne!(
        fine_tune("ft-refit", true),
        fir_1,
        "the read-out was not refitted"
    );
    // Another read-out config (longer taps): refused unless the read-out is refitted, then
    // fitted in its own shape with the loaded LSTM layers kept.
    let longer: roadsense::model::fir::FirConfig = serde_json::from_str(
        r#"{"taps": [{"every_samples": 1, "until_samples": 4}, {"every_samples": 4, "until_samples": 60}],
            "blocks": {"length_samples": 20, "count": 5}}"#,
    )
    .unwrap();
    let reshaped = |name: &str, refit: bool| init_from_one(name, &longer, refit);
    let err = reshaped("ft-other-keep", false).unwrap_err().to_string();
    assert!(
        err.contains("architecture") && err.contains("refit_fir_on_init_from"),
        "{err}"
    );
    reshaped("ft-other-refit", true).unwrap();
    let (fir_other, _) = weights("ft-other-refit");
    assert_eq!(
        fir_other.len(),
        fir_1.len() / (fir.lags().len() * 5 + 5 + 5 * 5) * (longer.lags().len() * 5 + 5 + 5 * 5),
        "the read-out has the new config's shape"
    );
    let lstm = |name: &str| values(load(name).layers[0].input_gate.input_transform.weight.val());
    let moved = lstm("one")
        .iter()
        .zip(lstm("ft-other-refit"))
        .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(moved < 1e-6, "the loaded LSTM layer moved by {moved}");
    // Window and streaming inference: the same until the window is full.
    let sim: roadsense::sim::SimConfig =
        serde_json::from_str(r#"{"speed_kmh": 60, "duration_s": 0.3, "seed": 99}"#).unwrap();
    let road = roadsense::sim::road_for(&sim, None).unwrap();
    let trace = roadsense::sim::simulate(&sim, &road).unwrap();
    // Window and streaming estimates of a checkpoint agree on the first `samples` samples.
    let modes_agree = |ck: &Path, samples: usize| {
        let estimate = |mode| {
            LstmRunner::load(ck, Backend::Flex, mode)
                .unwrap()
                .estimate(&trace, "run")
                .unwrap()
        };
        let (w, s) = (estimate(LstmMode::Window), estimate(LstmMode::Streaming));
        // To f32 rounding (measured: identical).
        for k in 0..samples {
            for wh in Wheel::ALL {
                assert!(
                    (w.fz_n[wh][k] - s.fz_n[wh][k]).abs() < 1e-6 * w.fz_n[wh][k].abs().max(1e3),
                    "{}, k {k}: {} vs {}",
                    ck.display(),
                    w.fz_n[wh][k],
                    s.fz_n[wh][k]
                );
            }
        }
    };
    modes_agree(&dir.join("three"), 15);
    // Start-up gains (read-outs per age band, edges 40 and 80 samples): with the LSTM
    // untrained (learning rate 1e-9; its head starts at zero) window and streaming inference
    // are the read-out alone, and agree at every age, across both band edges.
    let mut banded = fir.clone();
    banded.startup = Some(
        serde_json::from_str(r#"{"edges_samples": [40, 80], "fit_every_samples": 1}"#).unwrap(),
    );
    let mut c = tiny_train(&ds, &dir.join("bands"), 1);
    c.initial_learning_rate = 1e-9;
    c.model.fir = Some(banded);
    c.validate("tiny").unwrap();
    train::train(&c, Path::new("c.json"), false, None, &Quiet).unwrap();
    let ck = dir.join("bands");
    modes_agree(&ck, trace.rows());
    // Each band's read-out is its own fit.
    let m = {
        let ck = roadsense::train::checkpoint::Checkpoint::read(&ck).unwrap();
        let device = burn::prelude::Device::flex();
        ck.load_model_best(ck.model.init(&device)).unwrap()
    };
    let wt = m.fir.as_ref().unwrap().weight.val();
    let [rows, cols] = wt.dims();
    assert_eq!(cols, 24, "three bands of eight outputs");
    let v = wt.into_data().try_to_vec::<f32>().unwrap();
    let band = |b: usize| -> Vec<f32> {
        (0..rows)
            .flat_map(|j| v[j * cols + b * 8..j * cols + b * 8 + 8].to_vec())
            .collect()
    };
    assert_ne!(band(0), band(1));
    assert_ne!(band(1), band(2));
    // Refusals, by field.
    let mut c = tiny_train(&ds, &dir.join("x"), 1);
    c.model.fir = Some(fir.clone());
    c.skip_init = train::SkipInit::LeastSquares;
    c.model.linear_skip = true;
    let err = c.validate("cfg.json").unwrap_err().to_string();
    assert!(
        err.contains("skip_init") && err.contains("model.fir"),
        "{err}"
    );
    c.skip_init = train::SkipInit::Random;
    c.training_mode = train::TrainingMode::Sequence;
    let err = c.validate("cfg.json").unwrap_err().to_string();
    assert!(err.contains("field model.fir"), "{err}");
    c.training_mode = train::TrainingMode::Window;
    let mut f = fir.clone();
    f.startup = Some(serde_json::from_str(r#"{"edges_samples": [80, 40]}"#).unwrap());
    c.model.fir = Some(f);
    let err = c.validate("cfg.json").unwrap_err().to_string();
    assert!(err.contains("model.fir.startup.edges_samples"), "{err}");
    c.model.fir = None;
    c.refit_fir_on_init_from = true;
    let err = c.validate("cfg.json").unwrap_err().to_string();
    assert!(err.contains("refit_fir_on_init_from"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The read-out's fit reports its progress to the end, writes the ridge it chose on the
/// validation runs beside the checkpoint, and a stop during it (Ctrl-C) fails clearly with
/// nothing saved.
#[test]
fn fir_fit_reports_progress_chooses_its_ridge_and_stops_cleanly() {
    let dir = scratch("fir-fit");
    let ds = tiny_dataset_with_stride(&dir, 4);
    let fir: roadsense::model::fir::FirConfig = serde_json::from_str(
        r#"{"taps": [{"every_samples": 2, "until_samples": 20}], "ridge_candidates": [1e-6, 1e-2, 10],
            "startup": {"edges_samples": [60], "fit_every_samples": 1}}"#,
    )
    .unwrap();
    let mut c = tiny_train(&ds, &dir.join("ck"), 1);
    c.model.fir = Some(fir);
    c.validate("tiny").unwrap();
    struct Seen(std::sync::Mutex<Vec<(usize, usize)>>, bool);
    impl TrainObserver for Seen {
        fn fit(&self, done: usize, total: usize) {
            self.0.lock().unwrap().push((done, total));
        }
        fn should_stop(&self) -> bool {
            self.1
        }
    }
    let stopping = Seen(Default::default(), true);
    let err = train::train(&c, Path::new("c.json"), false, None, &stopping).unwrap_err();
    assert!(err.to_string().contains("interrupted"), "{err}");
    assert!(
        !dir.join("ck/checkpoint.json").exists(),
        "a stopped fit saved a checkpoint"
    );
    assert_eq!(
        stopping.0.lock().unwrap().len(),
        1,
        "the fit went on after the stop"
    );
    let seen = Seen(Default::default(), false);
    train::train(&c, Path::new("c.json"), false, None, &seen).unwrap();
    let calls = seen.0.lock().unwrap().clone();
    let total = calls[0].1;
    assert!(total > 0 && calls.iter().all(|&(_, t)| t == total));
    assert!(
        calls.windows(2).all(|w| w[1].0 > w[0].0),
        "progress not increasing"
    );
    assert_eq!(
        calls.last().unwrap().0,
        total,
        "progress did not reach the end"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("ck/fir-fit.json")).unwrap()).unwrap();
    let bands = report.as_array().unwrap();
    assert_eq!(bands.len(), 2, "a choice per band");
    for band in bands {
        let chosen = band["chosen"].as_array().unwrap();
        assert_eq!(chosen.len(), 8);
        // Each chosen ridge is a candidate and has the least validation error of its output.
        let mse = band["validation_mse"].as_array().unwrap();
        for (o, r) in chosen.iter().enumerate() {
            let c = [1e-6, 1e-2, 10.0]
                .iter()
                .position(|v| *v == r.as_f64().unwrap())
                .expect("a candidate");
            let of = |k: usize| mse[k][o].as_f64().unwrap();
            assert!((0..3).all(|k| of(c) <= of(k)), "output {o}");
        }
    }
}

#[test]
fn noise_augmentation_is_deterministic_spans_its_levels_and_trains_with_resume() {
    use roadsense::dataset::Dataset;
    use roadsense::sensors::NoiseCase;
    use roadsense::train::augment::{Draw, NoiseAugmentation};
    let dir = scratch("augment");
    let ds_dir = tiny_dataset(&dir);
    let ds = Dataset::load(&ds_dir).unwrap();
    let aug: NoiseAugmentation =
        serde_json::from_value(serde_json::json!({"clean_fraction": 0.0, "per_channel": false}))
            .unwrap();
    let a = aug.apply(&ds, 7, Draw::Epoch(3)).unwrap();
    let b = aug.apply(&ds, 7, Draw::Epoch(3)).unwrap();
    let c = aug.apply(&ds, 7, Draw::Epoch(4)).unwrap();
    assert_eq!(
        a.runs, b.runs,
        "the same (seed, epoch) draws the same noise"
    );
    assert_ne!(a.runs, c.runs, "another epoch draws other noise");
    assert!(
        a.runs
            .iter()
            .zip(&ds.runs)
            .all(|(x, y)| x.outputs == y.outputs)
    );
    // Per run one level u·√scale_max·σ_case1 on every channel: the ratio of the added
    // noise's variance to case 1's is u²·scale_max ≤ scale_max, the same on every channel.
    let v = NoiseCase::Case1.variances();
    for (noisy, clean) in a.runs.iter().zip(&ds.runs) {
        let ratios: Vec<f64> = ds
            .manifest
            .input_names
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let n = clean.samples as f64;
                let mean_sq = (0..clean.samples)
                    .map(|k| (noisy.input(k)[j] as f64 - clean.input(k)[j] as f64).powi(2))
                    .sum::<f64>()
                    / n;
                mean_sq / v.of_column(name).unwrap()
            })
            .collect();
        let max = ratios.iter().cloned().fold(0.0, f64::max);
        let min = ratios.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(max <= 8.0 / 3.0 * 1.3, "ratios {ratios:?}");
        // 600 samples per channel: the sample variance is within ±25 % of its level.
        assert!(min >= 0.6 * max - 1e-6, "one level per run: {ratios:?}");
    }
    // All clean: nothing changes.
    let none: NoiseAugmentation =
        serde_json::from_value(serde_json::json!({"clean_fraction": 1.0})).unwrap();
    assert_eq!(none.apply(&ds, 7, Draw::Fit).unwrap().runs, ds.runs);
    // A bad level is refused by field name.
    let bad: NoiseAugmentation =
        serde_json::from_value(serde_json::json!({"scale_max": -1.0})).unwrap();
    let e = bad.validate("t.json").unwrap_err().to_string();
    assert!(e.contains("noise_augmentation.scale_max"), "{e}");
    // Training with it is deterministic and resumes to the same bytes.
    let with = |ck: &Path, epochs: usize| {
        let mut c = tiny_train(&ds_dir, ck, epochs);
        c.noise_augmentation = Some(serde_json::from_value(serde_json::json!({})).unwrap());
        c
    };
    let (x, y) = (dir.join("x"), dir.join("y"));
    train::train(&with(&x, 2), Path::new("x.json"), false, None, &Quiet).unwrap();
    train::train(&with(&y, 1), Path::new("y.json"), false, None, &Quiet).unwrap();
    train::train(&with(&y, 2), Path::new("y.json"), true, None, &Quiet).unwrap();
    assert_eq!(
        std::fs::read(x.join("best.bpk")).unwrap(),
        std::fs::read(y.join("best.bpk")).unwrap()
    );
    let plain = dir.join("plain");
    train::train(
        &tiny_train(&ds_dir, &plain, 2),
        Path::new("p.json"),
        false,
        None,
        &Quiet,
    )
    .unwrap();
    assert_ne!(
        std::fs::read(x.join("last-2.bpk"))
            .ok()
            .or_else(|| std::fs::read(x.join("best.bpk")).ok()),
        std::fs::read(plain.join("best.bpk")).ok(),
        "the noise reached the training"
    );
}

/// The noise-adaptive read-out (`model.fir.noise`): one read-out per start-up band and noise
/// level, fitted from one clean Gram matrix with the features' noise covariance added; the
/// level measured online blends them. Checks: window, per-sample streaming and whole-run
/// streaming agree on a noisy run (across a band edge and the meter's updates); on noise
/// case 2 it has a smaller force error than the same read-out fitted without noise levels
/// (the independent reference: the truth of the plant), and on clean runs it is the same
/// read-out at level 0 (its level-0 weights equal the non-adaptive fit's).
#[test]
fn noise_adaptive_readout_holds_under_noise_and_streams() {
    let dir = scratch("fir-noise");
    let ds = tiny_dataset_with_stride(&dir, 4);
    let fir: roadsense::model::fir::FirConfig = serde_json::from_str(
        r#"{"taps": [{"every_samples": 1, "until_samples": 4}, {"every_samples": 4, "until_samples": 40}],
            "blocks": {"length_samples": 20, "count": 5},
            "startup": {"edges_samples": [40], "fit_every_samples": 1}}"#,
    )
    .unwrap();
    let train_into = |name: &str, levels: Option<&[f64]>| {
        let mut c = tiny_train(&ds, &dir.join(name), 1);
        c.initial_learning_rate = 1e-9;
        let mut f = fir.clone();
        f.noise = levels.map(|l| roadsense::model::fir::NoiseLevels { levels: l.to_vec() });
        c.model.fir = Some(f);
        c.validate("tiny").unwrap();
        train::train(&c, Path::new("c.json"), false, None, &Quiet).unwrap();
        dir.join(name)
    };
    let (plain, adaptive) = (
        train_into("plain", None),
        train_into("adaptive", Some(&[0.0, 1.0, 4.0])),
    );
    let fir_weights = |ck: &Path| {
        let ck = roadsense::train::checkpoint::Checkpoint::read(ck).unwrap();
        let device = burn::prelude::Device::flex();
        let m = ck.load_model_best(ck.model.init(&device)).unwrap();
        let w = m.fir.as_ref().unwrap().weight.val();
        let [rows, cols] = w.dims();
        (w.into_data().try_to_vec::<f32>().unwrap(), rows, cols)
    };
    let ((wp, rows, cols_p), (wa, _, cols_a)) = (fir_weights(&plain), fir_weights(&adaptive));
    assert_eq!(
        (cols_p, cols_a),
        (16, 48),
        "2 bands × (1 | 3 levels) × 8 outputs"
    );
    // Read-out r's weights of row j.
    let readout = |w: &[f32], cols: usize, r: usize| -> Vec<f32> {
        (0..rows)
            .flat_map(|j| w[j * cols + r * 8..j * cols + r * 8 + 8].to_vec())
            .collect()
    };
    for band in 0..2 {
        assert_eq!(
            readout(&wa, 48, band * 3),
            readout(&wp, 16, band),
            "level 0 of band {band} is not the plain fit"
        );
        let norm = |v: Vec<f32>| v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        let (n0, n1, n4) = (
            norm(readout(&wa, 48, band * 3)),
            norm(readout(&wa, 48, band * 3 + 1)),
            norm(readout(&wa, 48, band * 3 + 2)),
        );
        assert!(
            n4 < n1 && n1 < n0,
            "band {band}: weights {n0} {n1} {n4} do not shrink with noise"
        );
    }
    let sim = |noise: &str, seed: u64| {
        let sim: roadsense::sim::SimConfig = serde_json::from_value(serde_json::json!({
            "speed_kmh": 60, "duration_s": 0.6, "seed": seed, "noise": noise
        }))
        .unwrap();
        let road = roadsense::sim::road_for(&sim, None).unwrap();
        roadsense::sim::simulate(&sim, &road).unwrap()
    };
    let estimate = |ck: &Path, mode, trace: &roadsense::io::Table| {
        LstmRunner::load(ck, Backend::Flex, mode)
            .unwrap()
            .estimate(trace, "run")
            .unwrap()
    };
    let noisy = sim("case2", 77);
    let w = estimate(&adaptive, LstmMode::Window, &noisy);
    let s = estimate(&adaptive, LstmMode::Streaming, &noisy);
    let mut stepped = LstmRunner::load(&adaptive, Backend::Flex, LstmMode::Streaming).unwrap();
    stepped.per_sample = true;
    let p = stepped.estimate(&noisy, "run").unwrap();
    for k in 0..noisy.rows() {
        for wh in Wheel::ALL {
            // The read-out's sums in another order per mode (measured: at most 1.0e-2 N).
            let tol = 0.05;
            assert!(
                (w.fz_n[wh][k] - s.fz_n[wh][k]).abs() < tol,
                "k {k}: window {} run {}",
                w.fz_n[wh][k],
                s.fz_n[wh][k]
            );
            assert!(
                (w.fz_n[wh][k] - p.fz_n[wh][k]).abs() < tol,
                "k {k}: window {} step {}",
                w.fz_n[wh][k],
                p.fz_n[wh][k]
            );
        }
    }
    // Force RMS error after the first 0.1 s, over wheels and three noisy runs.
    let error = |ck: &Path, noise: &str| -> f64 {
        let mut sq = 0.0;
        let mut n = 0.0;
        for seed in [77, 78, 79] {
            let trace = sim(noise, seed);
            let e = estimate(ck, LstmMode::Streaming, &trace);
            for wh in Wheel::ALL {
                let truth = trace.get(&wheel_column("fz", wh, "n")).unwrap();
                for k in 100..trace.rows() {
                    sq += (e.fz_n[wh][k] - truth[k]).powi(2);
                    n += 1.0;
                }
            }
        }
        (sq / n).sqrt()
    };
    let (plain_noisy, adaptive_noisy) = (error(&plain, "case2"), error(&adaptive, "case2"));
    assert!(
        adaptive_noisy < 0.7 * plain_noisy,
        "case 2: adaptive {adaptive_noisy} N vs plain {plain_noisy} N"
    );
    let (plain_clean, adaptive_clean) = (error(&plain, "none"), error(&adaptive, "none"));
    eprintln!(
        "force RMS error: case 2 adaptive {adaptive_noisy:.0} N, plain {plain_noisy:.0} N; clean {adaptive_clean:.0} N, {plain_clean:.0} N"
    );
    assert!(
        adaptive_clean < 1.1 * plain_clean,
        "clean: adaptive {adaptive_clean} N vs plain {plain_clean} N"
    );
    // A bad level list is refused by field.
    let mut c = tiny_train(&ds, &dir.join("x"), 1);
    let mut f = fir.clone();
    f.noise = Some(roadsense::model::fir::NoiseLevels {
        levels: vec![0.5, 1.0],
    });
    c.model.fir = Some(f);
    let err = c.validate("cfg.json").unwrap_err().to_string();
    assert!(err.contains("model.fir.noise.levels"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The read-out's fit from the lag structure of its features (`model/fir/lag_gram.rs`) is the
/// fit from the normal equations summed row by row (the direct reference), to 1e-6
/// relative, with start-up bands, windows every 2nd sample, block means, validation-chosen
/// ridges and noise levels.
#[test]
fn the_lag_structured_fit_is_the_direct_fit() {
    use roadsense::model::fir::{GramMethod, fit_fir};
    let dir = scratch("lag-fit");
    let ds_dir = tiny_dataset_with_stride(&dir, 2);
    let ds = roadsense::dataset::Dataset::load(&ds_dir).unwrap();
    let config: roadsense::model::fir::FirConfig = serde_json::from_str(
        r#"{"taps": [{"every_samples": 1, "until_samples": 3}, {"every_samples": 5, "until_samples": 40}],
            "blocks": {"length_samples": 7, "count": 6},
            "ridge_candidates": [1e-6, 1e-3],
            "startup": {"edges_samples": [30, 90], "fit_every_samples": 1},
            "noise": {"levels": [0, 2]}}"#,
    )
    .unwrap();
    config.validate("t").unwrap();
    let mut layout = config.layout(5);
    layout.reference = vec![0.3, 0.5, 0.2, 0.1, 0.4];
    let fir = roadsense::model::fir::FirInputs::new(&ds, &layout);
    let n = layout.inputs + layout.extra();
    // Any symmetric positive semi-definite noise covariance serves the comparison.
    let sigma = nalgebra::DMatrix::<f64>::from_fn(n, n, |i, j| {
        if i == j {
            0.05
        } else {
            0.01 / (1.0 + (i as f64 - j as f64).abs())
        }
    });
    let train = ds.windows(roadsense::dataset::Split::Train);
    let validation = ds.windows(roadsense::dataset::Split::Validation);
    let fit = |method| {
        fit_fir(
            &ds,
            &fir,
            &train,
            &validation,
            &config,
            Some(&sigma),
            &[],
            method,
            &|_, _| true,
        )
        .unwrap()
    };
    let (lags, rows) = (fit(GramMethod::Lags), fit(GramMethod::Rows));
    let (wl, bl, cl) = (lags.w, lags.bias, lags.choices);
    let (wr, br, cr) = (rows.w, rows.bias, rows.choices);
    assert_eq!(wl.len(), n * 3 * 2 * 8, "3 bands × 2 levels × 8 outputs");
    let scale = wr.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
    for (a, b) in wl.iter().zip(&wr).chain(bl.iter().zip(&br)) {
        assert!(
            (a - b).abs() <= 1e-6 * scale.max(1.0),
            "{a} vs {b} (scale {scale})"
        );
    }
    let chosen = |c: &[roadsense::ridge::RidgeChoice]| -> Vec<Vec<f64>> {
        c.iter().map(|r| r.chosen.clone()).collect()
    };
    assert_eq!(chosen(&cl), chosen(&cr), "the same ridges chosen");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The LSTM payload option (`infer --payload`, eval `"payload": true`): on the shipped
/// `wheels` over a car 15 % heavier (nonlinear plant, 9 s), the forces move by exactly the
/// static load of the tracked mass, the tracked mass and static loads are written, and the
/// mass moves from the nominal toward the true one (the heave balance's accuracy itself is
/// tested on the linear car in tests/dkf_ui.rs). A checkpoint without wheel accelerometers
/// (`paper`) is refused by name.
#[test]
fn the_lstm_payload_option_carries_the_tracked_static_load() {
    use roadsense::sim::{self, SimConfig, VehicleSource};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = SimConfig::load(&root.join("configs/sim/c60.json")).unwrap();
    config.seed = 31;
    let nominal = roadsense::vehicle::VehicleParams::paper_sedan();
    if let VehicleSource::Inline(p) = &mut config.vehicle {
        p.sprung_mass_kg *= 1.15;
    }
    let road = sim::road_for(&config, None).unwrap();
    let run = sim::simulate(&config, &road).unwrap();
    let ck = root.join("checkpoints/wheels");
    let mut plain = LstmRunner::load(&ck, Backend::Flex, LstmMode::Streaming).unwrap();
    let base = plain.estimate(&run, "heavy run").unwrap();
    assert!(base.extra.is_empty());
    let mut heavy = LstmRunner::load(&ck, Backend::Flex, LstmMode::Streaming).unwrap();
    heavy.enable_payload(nominal.clone()).unwrap();
    let out = heavy.estimate(&run, "heavy run").unwrap();
    let column = |name: &str| -> &Vec<f64> {
        &out.extra
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("{name}"))
            .1
    };
    let mass = column("est_sprung_mass_kg");
    let statics = nominal.static_tire_force_n();
    for wh in Wheel::ALL {
        let st = column(&wheel_column("est_static_fz", wh, "n"));
        for k in (0..run.rows()).step_by(97) {
            // The force moved by the change of the static load the option believes.
            let moved = out.fz_n[wh][k] - base.fz_n[wh][k];
            let believed = st[k] - statics[wh];
            assert!(
                (moved - believed).abs() < 1e-6,
                "{} sample {k}: {moved} vs {believed}",
                wh.name()
            );
        }
    }
    let last = *mass.last().unwrap();
    assert!(
        last > nominal.sprung_mass_kg * 1.05 && last < nominal.sprung_mass_kg * 1.25,
        "tracked {last} kg, nominal {} kg, true {} kg",
        nominal.sprung_mass_kg,
        nominal.sprung_mass_kg * 1.15
    );
    let mut paper = LstmRunner::load(
        &root.join("checkpoints/paper"),
        Backend::Flex,
        LstmMode::Streaming,
    )
    .unwrap();
    let e = paper.enable_payload(nominal).unwrap_err().to_string();
    assert!(
        e.contains("wheel accelerometers") && e.contains("meas_zu_ddot_lf_mps2"),
        "{e}"
    );
}

/// The LSTM load-transfer option (`infer --load-transfer`): over 40 → 100 km/h in 8 s
/// (`configs/sim/speed_40_100.json`, a ≈ 2.08 m/s² after its first second) the forces move by
/// `∓ m a_x h / (2 l)` — front down, rear up, their sum unchanged — against the formula with
/// the car's total mass, CG height and wheelbase at mid-run (within 10 %: the speed is
/// measured, quantised and low-passed at 1 Hz).
#[test]
fn the_lstm_load_transfer_option_moves_load_from_front_to_rear() {
    use roadsense::sim::{self, SimConfig};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = SimConfig::load(&root.join("configs/sim/speed_40_100.json")).unwrap();
    let run = sim::simulate(&config, &sim::road_for(&config, None).unwrap()).unwrap();
    let ck = root.join("checkpoints/wheels");
    let car = roadsense::vehicle::VehicleParams::paper_sedan();
    let mut plain = LstmRunner::load(&ck, Backend::Flex, LstmMode::Streaming).unwrap();
    let base = plain.estimate(&run, "40-100").unwrap();
    let mut lt = LstmRunner::load(&ck, Backend::Flex, LstmMode::Streaming).unwrap();
    lt.load_transfer =
        Some(roadsense::estimators::dkf_ui::LoadTransfer::with_default_lowpass(car.clone()));
    let out = lt.estimate(&run, "40-100").unwrap();
    let h = car.cg_height_m().unwrap();
    // The true forward acceleration of the plant around mid-run.
    let ax = run.get("ax_mps2").unwrap();
    let k = run.rows() / 2;
    let a = ax[k - 500..k + 500].iter().sum::<f64>() / 1000.0;
    let want = car.total_mass_kg() * a * h / (2.0 * car.wheelbase_m());
    let d = PerWheel::from_fn(|wh| out.fz_n[wh][k] - base.fz_n[wh][k]);
    assert!((d.0.iter().sum::<f64>()).abs() < 1e-6, "{d:?}");
    for wh in Wheel::ALL {
        let expect = if wh.is_front() { -want } else { want };
        assert!(
            (d[wh] - expect).abs() < 0.1 * want.abs(),
            "wheel {}: moved {} N, formula {expect} N (a = {a} m/s²)",
            wh.name(),
            d[wh]
        );
    }
}

/// A model trained on decimated data (every 2nd sample, anti-aliased) trains, and infers on a
/// 1 kHz run: the window mode's windows take every 2nd sample back from each sample; the
/// streaming mode steps on every 2nd sample and holds its estimate in between — so before the
/// first full window the two agree on the even samples, and the stream's odd samples repeat
/// the even ones.
#[test]
fn a_decimated_model_trains_and_its_modes_agree_on_the_samples_it_steps() {
    let dir = scratch("decimated");
    let config: DataConfig = serde_json::from_value(serde_json::json!({
        "input_set": "paper", "window": 16, "stride": 25, "decimation": 2,
        "scenarios": [{"name": "c60", "runs": 5, "duration_s": 0.6, "speed_kmh": 60}],
        "validation_fraction": 0.2, "test_fraction": 0.2, "seed": 3
    }))
    .unwrap();
    let ds = dir.join("ds");
    generate::generate(&config, &ds, &|_, _| {}).unwrap();
    let ck = dir.join("ck");
    let logs = train::train(
        &tiny_train(&ds, &ck, 2),
        Path::new("t.json"),
        false,
        None,
        &Quiet,
    )
    .unwrap();
    assert_eq!(logs.len(), 2);
    assert!(
        logs.iter()
            .all(|l| l.train_loss.is_finite() && l.validation_loss.is_finite())
    );
    let sim: roadsense::sim::SimConfig =
        serde_json::from_str(r#"{"speed_kmh": 60, "duration_s": 0.3, "seed": 99}"#).unwrap();
    let road = roadsense::sim::road_for(&sim, None).unwrap();
    let run = roadsense::sim::simulate(&sim, &road).unwrap();
    let estimate = |mode| {
        LstmRunner::load(&ck, Backend::Flex, mode)
            .unwrap()
            .estimate(&run, "run")
            .unwrap()
    };
    let (w, s) = (estimate(LstmMode::Window), estimate(LstmMode::Streaming));
    assert_eq!(s.fz_n[Wheel::Lf].len(), run.rows());
    // The first full window ends at (16 − 1)·2 = 30.
    for k in 0..30 {
        for wh in Wheel::ALL {
            let (a, b) = (w.fz_n[wh][k], s.fz_n[wh][k]);
            if k % 2 == 0 {
                assert!((a - b).abs() < 1e-6 * a.abs().max(1e3), "k {k}: {a} vs {b}");
            } else {
                assert_eq!(
                    b,
                    s.fz_n[wh][k - 1],
                    "k {k}: the stream holds between steps"
                );
            }
        }
    }
    assert!(
        (1..30)
            .step_by(2)
            .any(|k| w.fz_n[Wheel::Lf][k] != s.fz_n[Wheel::Lf][k]),
        "the window mode estimates the odd samples from their own windows"
    );
}
