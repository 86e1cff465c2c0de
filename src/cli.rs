//! Command-line definitions (clap) for every subcommand of CONVENTIONS.md.

use clap::{Args, Parser, Subcommand, ValueEnum};
use roadsense::dataset::Split;
use roadsense::estimators::lstm::LstmMode;
use roadsense::sensors::NoiseCase;
use roadsense::sim::PlantKind;
use roadsense::train::Backend;

/// `--plant`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum PlantArg {
    Linear,
    Nonlinear,
}

impl From<PlantArg> for PlantKind {
    fn from(p: PlantArg) -> Self {
        match p {
            PlantArg::Linear => PlantKind::Linear,
            PlantArg::Nonlinear => PlantKind::Nonlinear,
        }
    }
}

/// `--noise`: the paper's sensor noise cases.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum NoiseArg {
    None,
    Case1,
    Case2,
}

impl From<NoiseArg> for NoiseCase {
    fn from(n: NoiseArg) -> Self {
        match n {
            NoiseArg::None => NoiseCase::None,
            NoiseArg::Case1 => NoiseCase::Case1,
            NoiseArg::Case2 => NoiseCase::Case2,
        }
    }
}

/// `--estimator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EstimatorArg {
    DkfUi,
    Lstm,
    /// An LSTM and a DKF-UI combined by a fusion config (`--config configs/fusion/*.json`).
    Fusion,
    /// A wheelbase read-out (`--checkpoint`, a folder `roadsense fit` wrote): taps that follow
    /// the measured speed.
    Wheelbase,
}

/// `--mode`: LSTM inference mode.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModeArg {
    Window,
    Streaming,
}

impl From<ModeArg> for LstmMode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Window => LstmMode::Window,
            ModeArg::Streaming => LstmMode::Streaming,
        }
    }
}

/// `--backend`: burn CPU backend.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BackendArg {
    Flex,
    Ndarray,
}

impl From<BackendArg> for Backend {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Flex => Backend::Flex,
            BackendArg::Ndarray => Backend::Ndarray,
        }
    }
}

/// `--split`: where an imported log goes.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SplitArg {
    Train,
    Validation,
    Test,
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Self {
        match s {
            SplitArg::Train => Split::Train,
            SplitArg::Validation => Split::Validation,
            SplitArg::Test => Split::Test,
        }
    }
}
use std::path::PathBuf;

/// Estimate road profiles and tyre normal forces from body sensors.
#[derive(Debug, Parser)]
#[command(name = "roadsense", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Synthesise an ISO 8608 road (two tracks) and write it as CSV plus its JSON sidecar.
    #[command(
        after_help = "Example:\n  roadsense road --class C --length-m 1000 --dx-m 0.05 --seed 7 --out road.csv"
    )]
    Road(RoadArgs),
    /// Evaluate the MF 5.2 tyre model at one operating point; prints {"fx_n", "fy_n", "mz_nm"}.
    #[command(
        after_help = "Example:\n  roadsense tire --tir configs/tires/sedan_245_40R18_pac2002.tir --fz-n 6000 --kappa 0.05 --alpha-rad 0\n  roadsense tire --tir configs/tires/mf52_235_85R16_example.tir --fz-n 6000 --sweep sweep.csv"
    )]
    Tire(TireArgs),
    /// Drive the car over a road and write every signal (run CSV + JSON sidecar).
    #[command(
        after_help = "Example:\n  roadsense simulate --config configs/sim/c60.json --out runs/c60.csv"
    )]
    Simulate(SimulateArgs),
    /// Generate a labelled dataset from the plant, or import a logged CSV.
    #[command(
        after_help = "Example:\n  roadsense dataset --config configs/data/paper.json --out datasets/paper"
    )]
    Dataset(DatasetArgs),
    /// Train the LSTM estimator from a JSON config (resumable; Ctrl-C stops after saving).
    #[command(
        after_help = "Example:\n  roadsense train --config configs/train/paper.json [--resume]"
    )]
    Train(TrainArgs),
    /// Run an estimator (dkf-ui or lstm) over a run CSV; writes t_s and the est_* columns.
    #[command(
        after_help = "Example:\n  roadsense infer --estimator dkf-ui --input runs/c60.csv --out est.csv"
    )]
    Infer(InferArgs),
    /// Evaluate estimators side by side on the same runs; writes table6.csv/.md (and cases.csv).
    #[command(
        after_help = "Example:\n  roadsense eval --config configs/eval/table6.json --checkpoint checkpoints/paper --out reports/table6"
    )]
    Eval(EvalArgs),
    /// Random hyper-parameter search over the paper's Table 5 ranges: parallel, resumable, splittable.
    #[command(
        after_help = "Examples:\n  roadsense search --config configs/search/table5.json --out search/table5\n  roadsense search --config configs/search/table5.json --out search/table5 --trial-index 7\n  roadsense search --summarize search/table5 other-machine/table5"
    )]
    Search(SearchArgs),
    /// Fit a wheelbase read-out (linear, its history taps following the measured speed) on a dataset.
    #[command(
        after_help = "Example:\n  roadsense fit --config configs/readout/paper-speed.json --checkpoint runs/paper-speed"
    )]
    Fit(FitArgs),
    /// Export a checkpoint's weights as safetensors in PyTorch's nn.LSTM layout (+ normalisation JSON).
    #[command(
        after_help = "Example:\n  roadsense export --checkpoint checkpoints/paper --out model.safetensors"
    )]
    Export(ExportArgs),
    /// Reproduce the paper: Table 6 and the robustness studies into reports/paper, Table 6 printed.
    #[command(after_help = "Example:\n  roadsense reproduce --out reports/paper")]
    Reproduce(ReproduceArgs),
    /// Measure performance and write BENCHMARKS.md (road, plant, tyre, DKF-UI, CSV, LSTM, dataset).
    #[command(after_help = "Example:\n  roadsense bench --out BENCHMARKS.md")]
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
pub struct RoadArgs {
    /// ISO 8608 class, A to H.
    #[arg(long, default_value = "C")]
    pub class: String,
    /// Length of the road, m.
    #[arg(long = "length-m", default_value_t = 1000.0)]
    pub length_m: f64,
    /// Sample spacing, m.
    #[arg(long = "dx-m", default_value_t = 0.05)]
    pub dx_m: f64,
    /// Coherence of the right track with the left, 0 (independent) to 1.
    #[arg(long = "track-coherence", default_value_t = 0.0)]
    pub track_coherence: f64,
    /// Waviness w of the ISO spectrum.
    #[arg(long, default_value_t = 2.0)]
    pub waviness: f64,
    /// Seed of the random phases.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output CSV; the sidecar goes beside it with extension .json.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Simulation config (or a run's JSON sidecar, to make that run again).
    #[arg(long)]
    pub config: PathBuf,
    /// Drive over this road CSV (x_m,z_left_m,z_right_m) instead of synthesising one.
    #[arg(long)]
    pub road: Option<PathBuf>,
    /// Plant making the ground truth: linear or nonlinear.
    #[arg(long, value_enum)]
    pub plant: Option<PlantArg>,
    /// Sensor noise: none, case1 or case2.
    #[arg(long, value_enum)]
    pub noise: Option<NoiseArg>,
    /// Seed of the road and the noise (overrides the config).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output CSV; the sidecar goes beside it with extension .json.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct SearchArgs {
    /// Search config (JSON: base train config, trials, seed, space, budget, halving).
    #[arg(long, required_unless_present = "summarize")]
    pub config: Option<PathBuf>,
    /// Output folder (trials/, rungs/); shared by every machine of a split search.
    #[arg(long, required_unless_present = "summarize")]
    pub out: Option<PathBuf>,
    /// Run only trial K (for a job array); without it, all trials on a local worker pool.
    #[arg(long, value_name = "K")]
    pub trial_index: Option<usize>,
    /// Parallel trials on this machine, each a single-threaded process; default the core count.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Merge the results in these search folders into a leaderboard (written to the first).
    #[arg(long, num_args = 1.., value_name = "DIR", conflicts_with_all = ["config", "trial_index", "jobs"])]
    pub summarize: Option<Vec<PathBuf>>,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Markdown file to write the figures into (between generated markers); a JSON goes beside it.
    #[arg(long, default_value = "BENCHMARKS.md")]
    pub out: PathBuf,
    /// Few repeats: checks that the benchmarks run, for the test suite.
    #[arg(long)]
    pub quick: bool,
    /// Run only the groups whose name contains this (road, plant, tire, dkf-ui, wheelbase, csv, lstm, dataset).
    #[arg(long)]
    pub only: Option<String>,
    /// JSON written by `scripts/bench_pytorch.py` on this machine: adds PyTorch's figures and
    /// the ratios (`scripts/bench.sh` runs both back to back).
    #[arg(long)]
    pub pytorch: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct TireArgs {
    /// Tyre property file (.tir, MF 5.2 / PAC2002, SI units).
    #[arg(long)]
    pub tir: PathBuf,
    /// Vertical load, N (≥ 0; a negative value is read as a number and refused by name).
    #[arg(long = "fz-n", allow_negative_numbers = true)]
    pub fz_n: f64,
    /// Longitudinal slip κ (positive driving).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub kappa: f64,
    /// Slip angle, rad (ISO-W: positive gives a negative side force).
    #[arg(
        long = "alpha-rad",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub alpha_rad: f64,
    /// Camber (inclination) angle, rad.
    #[arg(
        long = "gamma-rad",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub gamma_rad: f64,
    /// Also write a CSV of a κ sweep (at --alpha-rad) and an α sweep (at --kappa), ±0.5.
    #[arg(long)]
    pub sweep: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct InferArgs {
    /// Which estimator: dkf-ui, lstm, or fusion (the two combined, `--config` a fusion config).
    #[arg(long, value_enum)]
    pub estimator: EstimatorArg,
    /// DKF-UI config (default: configs/dkfui/default.json, compiled in: the plant's own
    /// linearisation, the strongest preset on the tuning seeds); for `fusion`, the fusion
    /// config (configs/fusion/wheels.json).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// LSTM checkpoint folder, or a wheelbase read-out's folder.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Run CSV (as `simulate` writes, or imported); its sidecar, if present, gives the noise case.
    #[arg(long)]
    pub input: PathBuf,
    /// Output CSV of t_s and est_* columns.
    #[arg(long)]
    pub out: PathBuf,
    /// LSTM inference mode: window (the paper) or streaming (state carried, O(1) per sample).
    #[arg(long, value_enum, default_value = "window")]
    pub mode: ModeArg,
    /// burn CPU backend.
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: BackendArg,
    /// LSTM with wheel accelerometers: estimate the sprung mass online from the run's heave
    /// balance (the Table 2 car's suspension) and carry its static load in the forces; adds
    /// est_static_fz_*_n and est_sprung_mass_kg. (DKF-UI: configs/dkfui/payload.json.)
    #[arg(long)]
    pub payload: bool,
    /// LSTM: add the longitudinal load transfer from the measured speed (meas_speed_mps) to
    /// the forces, as the default DKF-UI does (a checkpoint trained at constant speed never
    /// saw it).
    #[arg(long)]
    pub load_transfer: bool,
}

#[derive(Debug, Args)]
pub struct FitArgs {
    /// Read-out config (configs/readout/*.json).
    #[arg(long)]
    pub config: PathBuf,
    /// Output folder (model.json, weights.bin).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Replace a read-out already in the folder.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Training config.
    #[arg(long)]
    pub config: PathBuf,
    /// Continue an interrupted run from its checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Start from this checkpoint's trained weights (fine-tuning).
    #[arg(long = "init-from")]
    pub init_from: Option<PathBuf>,
    /// Checkpoint folder to write (overrides the config's `checkpoint`; relative to the
    /// current folder), e.g. to retrain a shipped model into `runs/` without touching it.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// burn CPU backend (overrides the config).
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
}

#[derive(Debug, Args)]
pub struct DatasetArgs {
    /// Dataset config (scenarios, input set, windows, split).
    #[arg(
        long,
        required_unless_present = "from_csv",
        conflicts_with = "from_csv"
    )]
    pub config: Option<PathBuf>,
    /// Import this logged CSV instead of simulating (needs --mapping).
    #[arg(long = "from-csv", requires = "mapping")]
    pub from_csv: Option<PathBuf>,
    /// Column mapping of the log (roadsense name → log column, scale, offset).
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// Split the imported log goes to.
    #[arg(long, value_enum, default_value = "train")]
    pub split: SplitArg,
    /// Output folder (manifest.json and runs/).
    #[arg(long)]
    pub out: PathBuf,
    /// Write over a dataset in --out that another config (or an import) made; without it
    /// that is refused and nothing is changed. The same config resumes without it.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Checkpoint folder (its best weights are exported).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Output .safetensors file; the normalisation statistics go beside it as .json.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Evaluation config.
    #[arg(long)]
    pub config: PathBuf,
    /// Checkpoint for the config's first LSTM (overrides its `checkpoint`).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Output folder.
    #[arg(long, default_value = "reports/paper")]
    pub out: PathBuf,
    /// Regenerate the training data (the dataset configs/train/paper.json names, from configs/data/ of the same name) and retrain checkpoints/paper first (about 20 minutes on 2 cores; BENCHMARKS.md "Time to model").
    #[arg(long)]
    pub retrain: bool,
}
