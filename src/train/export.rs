//! Export to safetensors in PyTorch's `nn.LSTM` layout, with the normalisation statistics.

use super::checkpoint::Checkpoint;
use crate::error::{Error, Result};
use serde::Serialize;
use std::path::Path;

/// The version of the export format (EXPORT.md); raised when a field or layout changes.
pub const FORMAT_VERSION: u32 = 1;

/// The FIR read-out as inference needs it (EXPORT.md, "FIR read-out"): the tap spans, the
/// blocks and the start-up band edges; the fit's settings stay in the checkpoint.
#[derive(Debug, Clone, Serialize)]
pub struct FirSpec {
    pub taps: Vec<crate::model::fir::TapSpan>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blocks: Option<crate::model::fir::Blocks>,
    /// Start-up band edges, samples since the start of the run (empty: one band).
    pub startup_edges_samples: Vec<usize>,
    /// A noise-adaptive read-out's levels (multiples of noise case 1) and case 1's variance
    /// of each normalised input (EXPORT.md, "noise-adaptive read-out").
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub noise_levels: Vec<f64>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub noise_reference: Vec<f64>,
    /// The level of least expected error's table (EXPORT.md); absent: the mean level.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub noise_criterion: Vec<f64>,
}

/// What goes beside the weights: how to feed the model and read its outputs. Every field
/// is specified in EXPORT.md.
#[derive(Debug, Clone, Serialize)]
pub struct ExportMeta {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The roadsense version and git revision that wrote the file.
    pub roadsense_version: String,
    pub source_revision: String,
    pub layers: usize,
    pub hidden: usize,
    pub input_names: Vec<String>,
    pub output_names: Vec<String>,
    pub sample_rate_hz: f64,
    pub window: usize,
    pub decimation: usize,
    pub input_mean: Vec<f64>,
    pub input_std: Vec<f64>,
    pub output_mean: Vec<f64>,
    pub output_std: Vec<f64>,
    /// The memory front-end, when the model has one: the LSTM's input channels are the
    /// normalised inputs, then for each delay the inputs that many seconds earlier, then for
    /// each Laguerre bank (pole a = exp(−1/(rate·τ)), g = √(1 − a²)) and each input its
    /// functions y0[k] = a·y0[k−1] + g·x[k], yj[k] = a·yj[k−1] + y(j−1)[k−1] − a·y(j−1)[k],
    /// all from zero history; the extra channels standardised with `memory_mean`/`memory_std`.
    #[serde(skip_serializing_if = "crate::model::memory::MemoryConfig::is_empty")]
    pub memory: crate::model::memory::MemoryConfig,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub memory_mean: Vec<f64>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub memory_std: Vec<f64>,
    /// Whether the model has the linear skip path (`skip.weight` [8, channels], `skip.bias`
    /// [8]: the last step's LSTM input channels straight to the outputs).
    pub linear_skip: bool,
    /// The FIR read-out, when the model has one (weights `fir.weight` [8·bands, features],
    /// band-major, `fir.bias` [8·bands]): its features at the last step are the LSTM's input
    /// channels there, then for each tap lag L (samples: `every`, `2·every`, … past the
    /// previous span, up to `until`) the normalised inputs L samples earlier, then for each
    /// block j of B samples the inputs' means over samples i − (j+1)·B + 1 ..= i − j·B;
    /// samples before the start are 0. The rows of the band of the sample's age are used;
    /// its output is added to the head's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fir: Option<FirSpec>,
    /// `normalised = (x − mean)/std`; the model maps normalised inputs (batch, time, inputs)
    /// to normalised outputs at the last step; `y = normalised·std + mean`.
    pub usage: String,
}

/// The safetensors bytes and the metadata of a checkpoint's best weights.
pub fn export(dir: &Path) -> Result<(Vec<u8>, ExportMeta)> {
    let ck = Checkpoint::read(dir)?;
    let device = burn::prelude::Device::flex();
    let model = ck.load_model_best(ck.model.init(&device))?;
    let weights = model.pytorch_weights();
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = weights
        .iter()
        .map(|w| {
            (
                w.name.clone(),
                w.shape.clone(),
                w.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = bytes
        .iter()
        .map(|(n, s, b)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| Error::Invalid(format!("safetensors: {e}")))
        })
        .collect::<Result<_>>()?;
    let m = &ck.meta;
    let n = &m.normalization;
    let meta = ExportMeta {
        format_version: FORMAT_VERSION,
        roadsense_version: crate::VERSION.to_string(),
        source_revision: crate::GIT_REVISION.to_string(),
        layers: m.model.layers,
        hidden: m.model.hidden,
        input_names: m.input_names.clone(),
        output_names: m.output_names.clone(),
        sample_rate_hz: m.sample_rate_hz,
        window: m.window,
        decimation: m.decimation,
        input_mean: n.input_mean.clone(),
        input_std: n.input_std.clone(),
        output_mean: n.output_mean.clone(),
        output_std: n.output_std.clone(),
        memory: m.model.memory.clone(),
        memory_mean: n.memory_mean.clone(),
        memory_std: n.memory_std.clone(),
        linear_skip: m.model.linear_skip,
        fir: m
            .model
            .fir
            .as_ref()
            .zip(model.fir_layout.as_ref())
            .map(|(f, layout)| FirSpec {
                noise_levels: if layout.adaptive() {
                    layout.levels.clone()
                } else {
                    Vec::new()
                },
                noise_reference: layout.reference.clone(),
                noise_criterion: layout.criterion.clone(),
                taps: f.taps.clone(),
                blocks: f.blocks.clone(),
                startup_edges_samples: f
                    .startup
                    .as_ref()
                    .map(|s| s.edges_samples.clone())
                    .unwrap_or_default(),
            }),
        usage: if m.model.memory.is_empty() {
            "PyTorch: nn.LSTM(inputs, hidden, layers, batch_first=True) + nn.Linear(hidden, 8) on the last step".to_string()
        } else {
            "PyTorch: the memory front-end (field memory) over the whole run, then nn.LSTM(channels, hidden, layers, batch_first=True) + nn.Linear(hidden, 8) on the last step".to_string()
        } + if m.model.fir.is_some() {
            "; plus fir.weight·features + fir.bias (field fir)"
        } else {
            ""
        } + if m.model.linear_skip {
            "; plus skip.weight·channels + skip.bias at the last step"
        } else {
            ""
        } + "; specified in EXPORT.md",
    };
    let mut info = std::collections::HashMap::new();
    info.insert(
        "roadsense".to_string(),
        serde_json::to_string(&meta).expect("plain data"),
    );
    let out = safetensors::serialize(views, Some(info))
        .map_err(|e| Error::Invalid(format!("safetensors: {e}")))?;
    Ok((out, meta))
}
