//! LSTM figures: randomly initialised models of the paper's size (5 inputs, 2 × 64,
//! dropout 0.2, window 120, mini-batch 100, Adam) and 2 × 128, on the fused LSTM (Flex and
//! ndarray) and burn's built-in `Lstm` (the reference), plus the shipped checkpoint's 9 s
//! run end to end. Keys match `scripts/bench_pytorch.py`.

use burn::Tensor;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::Device;
use burn::tensor::{Distribution, TensorData};
use roadsense::bench::{self, Timing};
use roadsense::estimators::Estimator;
use roadsense::estimators::lstm::{LstmMode, LstmRunner};
use roadsense::io::Table;
use roadsense::model::stream::StreamingLstm;
use roadsense::model::{LstmKernel, ModelConfig};
use roadsense::train::Backend;

fn config(hidden: usize, kernel: LstmKernel) -> ModelConfig {
    ModelConfig {
        inputs: 5,
        layers: 2,
        hidden,
        dropout: 0.2,
        outputs: 8,
        kernel,
        memory: Default::default(),
        linear_skip: false,
        fir: None,
    }
}

fn kernel_label(kernel: LstmKernel) -> &'static str {
    match kernel {
        LstmKernel::Fused => "fused",
        LstmKernel::Burn => "burn Lstm",
    }
}

/// One Adam step on a mini-batch of 100 windows of 120, per window.
fn training(label: &str, device: Device, kernel: LstmKernel, hidden: usize, quick: bool) -> Timing {
    let (warmup, repeats) = if quick { (1, 2) } else { (3, 15) };
    device.seed(1);
    let mut model = config(hidden, kernel).init(&device);
    let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
    let x = Tensor::<3>::random([100, 120, 5], Distribution::Normal(0.0, 1.0), &device);
    let y = Tensor::<2>::random([100, 8], Distribution::Normal(0.0, 1.0), &device);
    let t = bench::time(
        &format!(
            "LSTM 2×{hidden} training, {}, {label}: mini-batch 100 × 120 (per window)",
            kernel_label(kernel)
        ),
        warmup,
        repeats,
        None,
        || {
            let diff = model.forward(x.clone()) - y.clone();
            let loss = (diff.clone() * diff).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(0.001, model.clone(), grads);
        },
    )
    .per(100.0);
    Timing {
        name: format!("{} → {:.0} windows/s", t.name, 1.0 / t.median_s),
        ..t
    }
}

fn inference(kernel: LstmKernel, hidden: usize, quick: bool) -> Timing {
    let device = Device::flex();
    device.seed(1);
    let model = config(hidden, kernel).init(&device).valid();
    let batch = Tensor::<3>::random([1000, 120, 5], Distribution::Normal(0.0, 1.0), &device);
    let t = bench::time(
        &format!(
            "LSTM 2×{hidden} batched inference, {}, Flex: b = 1000 windows (per window)",
            kernel_label(kernel)
        ),
        1,
        if quick { 2 } else { 7 },
        None,
        || model.forward(batch.clone()).into_data(),
    )
    .per(1000.0);
    Timing {
        name: format!("{} → {:.0} windows/s", t.name, 1.0 / t.median_s),
        ..t
    }
}

/// All LSTM figures; `run` is a 9 s run with the Table 1 columns.
pub fn timings(quick: bool, run: &Table, only: Option<&str>) -> anyhow::Result<Vec<Timing>> {
    let wanted = |group: &str| only.is_none_or(|o| group.contains(o));
    let mut out = training_timings(&wanted, quick);
    if wanted("lstm-infer-fused") {
        out.push(inference(LstmKernel::Fused, 64, quick).keyed("lstm_infer_b1000"));
    }
    if wanted("lstm-infer-fused-h128") {
        out.push(inference(LstmKernel::Fused, 128, quick).keyed("lstm_infer_h128_b1000"));
    }
    if wanted("lstm-infer-burn") {
        out.push(inference(LstmKernel::Burn, 64, quick));
    }
    if !wanted("lstm-window-stream-run")
        && !["lstm-window", "lstm-stream", "lstm-run"]
            .iter()
            .any(|g| wanted(g))
    {
        return Ok(out);
    }
    out.extend(streaming_timings(quick));
    out.extend(checkpoint_timings(run, quick)?);
    Ok(out)
}

/// A training step per window: the fused kernel on Flex and ndarray, burn's own `Lstm` on
/// Flex, for 2 × 64 and 2 × 128.
fn training_timings(wanted: &dyn Fn(&str) -> bool, quick: bool) -> Vec<Timing> {
    let mut out = Vec::new();
    for hidden in [64usize, 128] {
        if wanted(&format!("lstm-train-fused-flex-h{hidden}")) {
            out.push(
                training(
                    "Flex",
                    Device::flex().autodiff(),
                    LstmKernel::Fused,
                    hidden,
                    quick,
                )
                .keyed(&format!("lstm_train_h{hidden}")),
            );
        }
        if wanted(&format!("lstm-train-fused-ndarray-h{hidden}")) {
            #[allow(deprecated)] // ndarray stays a selectable backend
            let ndarray = Device::ndarray().autodiff();
            out.push(training(
                "ndarray",
                ndarray,
                LstmKernel::Fused,
                hidden,
                quick,
            ));
        }
        if wanted(&format!("lstm-train-burn-flex-h{hidden}")) {
            out.push(training(
                "Flex",
                Device::flex().autodiff(),
                LstmKernel::Burn,
                hidden,
                quick,
            ));
        }
    }
    out
}

/// The 2 × 64 LSTM one window at a time, a streaming step (plain and behind the shipped
/// memory front-end and skip), a whole 9 s run at once, and a step through burn tensors.
fn streaming_timings(quick: bool) -> Vec<Timing> {
    let mut out = Vec::new();
    let (warmup, repeats) = if quick { (1, 3) } else { (5, 51) };
    let device = Device::flex();
    device.seed(1);
    let model = config(64, LstmKernel::Fused).init(&device).valid();
    let one = Tensor::<3>::random([1, 120, 5], Distribution::Normal(0.0, 1.0), &device);
    out.push(
        bench::time(
            "LSTM 2×64 one window (120 samples), batch 1, fused, Flex",
            warmup,
            repeats,
            Some(0.0015),
            || model.forward(one.clone()).into_data(),
        )
        .keyed("lstm_window_b1"),
    );
    let mut stream = StreamingLstm::new(&model);
    let x = [0.3f32, -0.2, 0.1, 0.5, -0.4];
    let mut y = [0.0f32; 8];
    let steps = 1000;
    out.push(
        bench::time(
            "LSTM 2×64 one streaming step, state carried (allocation-free path)",
            warmup,
            repeats,
            Some(20e-6),
            || {
                for _ in 0..steps {
                    stream.step(std::hint::black_box(&x), &mut y);
                }
                y[0]
            },
        )
        .per(steps as f64)
        .keyed("lstm_stream_step"),
    );
    // A whole 9 s run (9001 samples) at once, the plain 2 × 64 LSTM as PyTorch's nn.LSTM
    // runs a sequence (its counterpart: one call over the run).
    let xs: Vec<f32> = (0..9001 * 5)
        .map(|k| ((k * 37 % 101) as f32 - 50.0) / 50.0)
        .collect();
    let mut ys = vec![0.0f32; 9001 * 8];
    out.push(
        bench::time(
            "LSTM 2×64: a 9 s run (9001 samples) at once (StreamingLstm::run)",
            1,
            if quick { 1 } else { 11 },
            None,
            || {
                stream.run(std::hint::black_box(&xs), &mut ys);
                ys[0]
            },
        )
        .keyed("lstm_run9s_whole_2x64"),
    );
    out.push(memory_step_timing(&device, warmup, repeats));
    let step_in = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [1, 5]), &device);
    let (_, state) = model.step(step_in.clone(), None);
    out.push(bench::time(
        "LSTM 2×64 one streaming step through burn tensors (fused, Flex)",
        warmup,
        repeats,
        None,
        || {
            model
                .step(step_in.clone(), Some(state.clone()))
                .0
                .into_data()
        },
    ));

    out
}

/// A streaming step of the shipped architecture: the memory front-end's 12 channels per
/// input and the skip path, behind the 2 × 64 LSTM.
fn memory_step_timing(device: &Device, warmup: usize, repeats: usize) -> Timing {
    // The shipped architecture: the memory front-end's 12 channels per input and the skip path.
    let memory: roadsense::model::memory::MemoryConfig = serde_json::from_str(
        r#"{"delays_s": [0.1], "laguerre": [{"time_constant_s": 0.3, "order": 6},
            {"time_constant_s": 1.0, "order": 4}]}"#,
    )
    .expect("valid memory config");
    let shipped = ModelConfig {
        memory: memory.clone(),
        linear_skip: true,
        fir: None,
        ..config(64, LstmKernel::Fused)
    };
    let mut front = roadsense::model::memory::FrontEnd::new(&memory, 5, 1000.0, &[], &[]);
    let mut channels = vec![0.0f32; front.channels()];
    let mut stream_memory = StreamingLstm::new(&shipped.init(device).valid());
    let (x, mut y, steps) = ([0.3f32, -0.2, 0.1, 0.5, -0.4], [0.0f32; 8], 1000);
    bench::time(
        "LSTM 2×64 + memory front-end (60 channels) + skip, one streaming step (allocation-free)",
        warmup,
        repeats,
        Some(20e-6),
        || {
            for _ in 0..steps {
                front.step(std::hint::black_box(&x), &mut channels);
                stream_memory.step(&channels, &mut y);
            }
            y[0]
        },
    )
    .per(steps as f64)
    .keyed("lstm_stream_step_memory")
}

/// The shipped `checkpoints/paper` over the 9 s run end to end (window mode, streaming a
/// step per sample and at once), when it is there.
fn checkpoint_timings(run: &Table, quick: bool) -> anyhow::Result<Vec<Timing>> {
    let mut out = Vec::new();
    let dir = std::path::Path::new("checkpoints/paper");
    if dir.join("checkpoint.json").exists() {
        for (mode, label, key, target) in [
            (
                LstmMode::Window,
                "window mode (the paper's; MATLAB: 0.921 s)",
                "lstm_run9s_window",
                None,
            ),
            (
                LstmMode::Streaming,
                "streaming mode, the whole run at once",
                "lstm_run9s_whole",
                Some(0.921 / 20.0),
            ),
        ] {
            let mut runner = LstmRunner::load(dir, Backend::Flex, mode)?;
            if mode == LstmMode::Streaming {
                // The deployment path, a step per sample, over the same 9 s (PyTorch's
                // counterpart steps its plain 2 × 64 LSTM sample by sample).
                runner.per_sample = true;
                out.push(
                    bench::time(
                        "LSTM checkpoints/paper: a 9 s run end to end, streaming mode, a step per sample",
                        1,
                        if quick { 1 } else { 7 },
                        None,
                        || runner.estimate(run, "bench run").expect("valid run"),
                    )
                    .keyed("lstm_run9s_stream"),
                );
                runner.per_sample = false;
            }
            out.push(
                bench::time(
                    &format!("LSTM checkpoints/paper: a 9 s run end to end, {label}"),
                    1,
                    if quick { 1 } else { 7 },
                    target,
                    || runner.estimate(run, "bench run").expect("valid run"),
                )
                .keyed(key),
            );
        }
    }
    Ok(out)
}
