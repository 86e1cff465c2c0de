//! The fused LSTM against burn's built-in `Lstm` (the reference): same weights, same
//! outputs, same gradients, on random inputs of several shapes, on Flex and ndarray.
//! (The hand-written backward pass is also checked against finite differences in
//! `src/model/fused/kernel.rs`.)

use burn::Tensor;
use burn::prelude::Device;
use burn::tensor::Distribution;
use roadsense::model::{LstmEstimator, LstmKernel, ModelConfig, StreamState};

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

fn assert_close(name: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "{name}: lengths");
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * scale,
            "{name}[{k}]: fused {x}, burn {y} (scale {scale})"
        );
    }
}

/// Every parameter gradient of the estimator, in a fixed order.
fn param_grads(model: &LstmEstimator, grads: &burn::tensor::Gradients) -> Vec<Vec<f32>> {
    let mut out = Vec::new();
    for layer in &model.layers {
        for gate in [
            &layer.input_gate,
            layer.forget_gate.as_ref().unwrap(),
            &layer.cell_gate,
            &layer.output_gate,
        ] {
            for lin in [&gate.input_transform, &gate.hidden_transform] {
                out.push(values(lin.weight.val().grad(grads).unwrap()));
                out.push(values(
                    lin.bias.as_ref().unwrap().val().grad(grads).unwrap(),
                ));
            }
        }
    }
    out.push(values(model.head.weight.val().grad(grads).unwrap()));
    out
}

/// The same randomly initialised model twice: burn's `Lstm` (the reference) and fused.
fn model_pair(
    device: &Device,
    inputs: usize,
    hidden: usize,
    layers: usize,
) -> (LstmEstimator, LstmEstimator) {
    let config = ModelConfig {
        inputs,
        layers,
        hidden,
        dropout: 0.0,
        outputs: 8,
        kernel: LstmKernel::Burn,
        memory: Default::default(),
        linear_skip: false,
        fir: None,
    };
    let reference = config.init(device);
    let mut fused = reference.clone();
    fused.kernel = LstmKernel::Fused;
    (fused, reference)
}

fn compare(device: Device, batch: usize, time: usize, inputs: usize, hidden: usize, layers: usize) {
    device.seed(7);
    let (fused, reference) = model_pair(&device, inputs, hidden, layers);
    let x = Tensor::<3>::random(
        [batch, time, inputs],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let h0 = Tensor::<2>::random([batch, hidden], Distribution::Normal(0.0, 0.5), &device);
    let c0 = Tensor::<2>::random([batch, hidden], Distribution::Normal(0.0, 0.5), &device);
    let weights = Tensor::<3>::random([batch, time, 8], Distribution::Normal(0.0, 1.0), &device);
    let state = StreamState {
        layers: (0..layers)
            .map(|_| burn::nn::LstmState::new(c0.clone(), h0.clone()))
            .collect(),
    };
    let mut results = Vec::new();
    for model in [&fused, &reference] {
        let xg = x.clone().require_grad();
        let (y, st) = model.forward_sequence(xg.clone(), Some(state.clone()));
        let last = st.layers.last().unwrap();
        // A loss that depends on every output step and on the final states.
        let loss = (y.clone() * weights.clone()).sum()
            + last.cell.clone().sum() * 0.3
            + last.hidden.clone().sum() * 0.7;
        let grads = loss.backward();
        let mut grads_all = param_grads(model, &grads);
        grads_all.push(values(xg.grad(&grads).unwrap()));
        results.push((values(y), values(last.cell.clone()), grads_all));
    }
    let shape = format!("b{batch} t{time} i{inputs} h{hidden} l{layers}");
    let (f, r) = (&results[0], &results[1]);
    assert_close(&format!("{shape} outputs"), &f.0, &r.0, 1e-5);
    assert_close(&format!("{shape} final cell"), &f.1, &r.1, 1e-5);
    for (k, (gf, gr)) in f.2.iter().zip(&r.2).enumerate() {
        assert_close(&format!("{shape} gradient #{k}"), gf, gr, 1e-4);
    }
}

#[test]
fn fused_matches_burn_lstm_on_flex() {
    compare(Device::flex().autodiff(), 3, 7, 5, 4, 1);
    compare(Device::flex().autodiff(), 5, 12, 5, 16, 2);
    compare(Device::flex().autodiff(), 1, 30, 9, 8, 3);
}

#[test]
#[allow(deprecated)] // ndarray stays a selectable backend
fn fused_matches_burn_lstm_on_ndarray() {
    compare(Device::ndarray().autodiff(), 4, 9, 5, 6, 2);
}

#[test]
fn window_mode_matches_without_autodiff() {
    let device = Device::flex();
    device.seed(3);
    let config = ModelConfig {
        inputs: 5,
        layers: 2,
        hidden: 12,
        dropout: 0.2,
        outputs: 8,
        kernel: LstmKernel::Burn,
        memory: Default::default(),
        linear_skip: false,
        fir: None,
    };
    let reference = config.init(&device);
    let mut fused = reference.clone();
    fused.kernel = LstmKernel::Fused;
    let x = Tensor::<3>::random([6, 20, 5], Distribution::Normal(0.0, 1.0), &device);
    let a = values(fused.forward(x.clone()));
    let b = values(reference.forward(x));
    assert_close("window outputs", &a, &b, 1e-5);
}

/// The allocation-free streaming step (with the linear skip path) against the estimator's
/// own (tensor) streaming step.
#[test]
fn allocation_free_streaming_matches_tensor_step() {
    use roadsense::model::stream::StreamingLstm;
    let device = Device::flex();
    device.seed(5);
    let config = ModelConfig {
        inputs: 5,
        layers: 2,
        hidden: 10,
        dropout: 0.2,
        outputs: 8,
        kernel: LstmKernel::Burn,
        memory: Default::default(),
        // With the skip path, which the allocation-free step adds by hand.
        linear_skip: true,
        fir: None,
    };
    let model = config.init(&device);
    let mut stream = StreamingLstm::new(&model);
    let xs = values(Tensor::<2>::random(
        [50, 5],
        Distribution::Normal(0.0, 1.0),
        &device,
    ));
    let mut state: Option<StreamState> = None;
    let mut y = vec![0.0f32; 8];
    for x in xs.chunks(5) {
        let (yt, st) = model.step(
            Tensor::<2>::from_data(burn::tensor::TensorData::new(x.to_vec(), [1, 5]), &device),
            state,
        );
        state = Some(st);
        stream.step(x, &mut y);
        assert_close("streaming step", &y, &values(yt), 1e-5);
    }
    stream.reset();
    stream.step(&xs[..5], &mut y);
    let (y0, _) = model.step(
        Tensor::<2>::from_data(
            burn::tensor::TensorData::new(xs[..5].to_vec(), [1, 5]),
            &device,
        ),
        None,
    );
    assert_close("after reset", &y, &values(y0), 1e-5);
}

/// A whole run at once (`StreamingLstm::run`: layer-wise input products, the FIR read-out
/// over all samples per feature) against the streaming steps from the zero state, sample by
/// sample: with a memory front-end's channels (the read-out's "now" rows wider than its raw
/// inputs), the skip path, tap spans, block means and three start-up bands, over a run
/// that crosses both band edges and ends off the kernel's block of samples.
#[test]
fn whole_run_equals_the_streaming_steps() {
    use roadsense::model::stream::StreamingLstm;
    let device = Device::flex();
    device.seed(11);
    let fir: roadsense::model::fir::FirConfig = serde_json::from_str(
        r#"{"taps": [{"every_samples": 1, "until_samples": 5}, {"every_samples": 3, "until_samples": 47}],
            "blocks": {"length_samples": 7, "count": 9},
            "startup": {"edges_samples": [37, 101]}}"#,
    )
    .unwrap();
    let memory: roadsense::model::memory::MemoryConfig = serde_json::from_str(
        r#"{"delays_s": [0.01], "laguerre": [{"time_constant_s": 0.05, "order": 2}]}"#,
    )
    .unwrap();
    for (skip, fir) in [(true, None), (false, Some(fir.clone())), (true, Some(fir))] {
        let config = ModelConfig {
            inputs: 5,
            layers: 2,
            hidden: 12,
            dropout: 0.0,
            outputs: 8,
            kernel: LstmKernel::Fused,
            memory: memory.clone(),
            linear_skip: skip,
            fir,
        };
        let model = config.init(&device);
        let with_fir = model.fir.is_some();
        let mut stream = StreamingLstm::new(&model);
        let (n, samples) = (stream.inputs(), 263);
        let xs = values(Tensor::<2>::random(
            [samples, n],
            Distribution::Normal(0.0, 1.0),
            &device,
        ));
        let mut steps = vec![0.0f32; samples * 8];
        for (x, y) in xs.chunks(n).zip(steps.chunks_mut(8)) {
            stream.step(x, y);
        }
        let mut whole = vec![0.0f32; samples * 8];
        stream.run(&xs, &mut whole);
        assert_close(
            &format!("run, fir {with_fir}, skip {skip}"),
            &whole,
            &steps,
            1e-5,
        );
        assert!(
            steps.iter().any(|v| v.abs() > 1e-2),
            "outputs all near zero"
        );
    }
}

/// Window mode (the paper's training): the fused top layer returns only its final state
/// (`fused_lstm_last`), so its backward never sees the zero gradients of the earlier steps;
/// outputs and every gradient against burn's `Lstm` over the whole window, sliced.
fn compare_window(device: Device, batch: usize, time: usize, hidden: usize, layers: usize) {
    device.seed(9);
    let (fused, reference) = model_pair(&device, 5, hidden, layers);
    let x = Tensor::<3>::random([batch, time, 5], Distribution::Normal(0.0, 1.0), &device);
    let weights = Tensor::<2>::random([batch, 8], Distribution::Normal(0.0, 1.0), &device);
    let mut results = Vec::new();
    for model in [&fused, &reference] {
        let xg = x.clone().require_grad();
        let y = model.forward(xg.clone());
        let grads = ((y.clone() * weights.clone()).sum()).backward();
        let mut grads_all = param_grads(model, &grads);
        grads_all.push(values(xg.grad(&grads).unwrap()));
        results.push((values(y), grads_all));
    }
    let shape = format!("window b{batch} t{time} h{hidden} l{layers}");
    let (f, r) = (&results[0], &results[1]);
    assert_close(&format!("{shape} outputs"), &f.0, &r.0, 1e-5);
    for (k, (gf, gr)) in f.1.iter().zip(&r.1).enumerate() {
        assert_close(&format!("{shape} gradient #{k}"), gf, gr, 1e-4);
    }
}

#[test]
fn window_mode_gradients_match_burn_lstm() {
    compare_window(Device::flex().autodiff(), 4, 11, 6, 1);
    compare_window(Device::flex().autodiff(), 6, 20, 16, 2);
}
