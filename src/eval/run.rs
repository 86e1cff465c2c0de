//! Evaluation runs: simulate the scenario's runs (nonlinear plant, road seeds disjoint from
//! training), run every estimator on the same runs, score them (CONVENTIONS.md metrics),
//! and aggregate mean ± standard deviation over seeds.

use super::metrics;
use crate::error::{Error, Result};
use crate::estimators::Estimator;
use crate::estimators::dkf_ui::{DkfUi, DkfUiConfig};
use crate::estimators::lstm::{LstmMode, LstmRunner};
use crate::io::Table;
use crate::sensors::NoiseCase;
use crate::sim::{self, SimConfig};
use crate::train::Backend;
use crate::wheel::{PerWheel, Wheel, wheel_column};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One estimator of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorSpec {
    /// Row label in the tables.
    pub label: String,
    /// `dkf-ui` or `lstm`.
    pub kind: EstimatorKind,
    /// DKF-UI config (relative to the eval config).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<String>,
    /// LSTM checkpoint (relative to the eval config); `--checkpoint` overrides the first LSTM's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// Skip (with a note in the report) when the checkpoint does not exist; default false.
    #[serde(default)]
    pub optional: bool,
    /// LSTM inference: `window` (the paper's, default) or `streaming` (state carried; ~30×
    /// faster here, and within a few per cent of window mode on the shipped checkpoints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    /// Shown in the report's plots (truth and at most three estimators a panel; the rest
    /// are in the tables). When no estimator is marked, the first three are shown.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub plot: bool,
    /// LSTM: the payload option — the sprung mass tracked online from the measured heave
    /// balance (the Table 2 car's suspension, as the DKF-UI's `estimate_payload`), its static
    /// load carried in the forces and written as `est_static_fz_*_n`, `est_sprung_mass_kg`;
    /// default false. (A DKF-UI takes it from its own config's `estimate_payload`.)
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub payload: bool,
    /// LSTM: the load-transfer option — the quasi-static longitudinal load transfer from the
    /// measured speed `meas_speed_mps` added to the forces (as the DKF-UI's
    /// `load_transfer`); default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub load_transfer: bool,
}

/// One case of a study: changes to the nominal scenario (plant only; estimators keep
/// their nominal models).
/// Which estimator an eval config entry runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// `dkf-ui`: the Kalman filter with unknown-input estimation (`config`: a DKF-UI preset).
    DkfUi,
    /// `lstm`: a trained checkpoint (`checkpoint`, `mode`).
    Lstm,
    /// `fusion`: an LSTM and a DKF-UI on the same run, combined by the weights of a fusion
    /// config (`config`, `configs/fusion/*.json`; [`crate::estimators::fusion`]).
    Fusion,
    /// `wheelbase`: a wheelbase read-out (`checkpoint`: a folder `roadsense fit` wrote;
    /// [`crate::estimators::wheelbase`]).
    Wheelbase,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Case {
    pub name: String,
    /// Another simulation config (e.g. C→D→C or 60→70→60 km/h).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseCase>,
    /// Sensor noise at this multiple of case 1's variances (a noise sweep; overrides
    /// `noise`). DKF-UI presets with `"r_si": "from-noise"` then take R from `noise`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_scale: Option<f64>,
    /// Per delivered column, a factor on its noise variance (the simulation config's
    /// `noise_channel_scale`: one sensor noisier than the others).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub noise_channel_scale: std::collections::BTreeMap<String, f64>,
    /// Plant sprung mass × this (the springs keep their design preload).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sprung_mass_scale: Option<f64>,
    /// Plant tyre stiffness × this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tire_stiffness_scale: Option<f64>,
    /// Plant roll inertia × this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roll_inertia_scale: Option<f64>,
}

fn default_settle() -> f64 {
    metrics::DEFAULT_SETTLE_S
}
fn default_cutoff() -> f64 {
    0.5
}

/// An evaluation config (`configs/eval/*.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// The nominal simulation config (relative to this file).
    pub scenario: String,
    /// Road/noise seeds (≥ 5; disjoint from the training datasets' seeds).
    pub seeds: Vec<u64>,
    /// MRMSE averages RMSE(k) over t ≥ settle_s; default 1.
    #[serde(default = "default_settle")]
    pub settle_s: f64,
    /// Band-limited metrics: zero-phase Butterworth high-pass at this cutoff; default 0.5 Hz.
    #[serde(default = "default_cutoff")]
    pub road_cutoff_hz: f64,
    pub estimators: Vec<EstimatorSpec>,
    /// Cases; the first is the nominal one Eq. 35 compares against. Default: one nominal case.
    #[serde(default)]
    pub cases: Vec<Case>,
}

/// Scores of one estimator on one run, per wheel.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunScores {
    pub force_mrmse: PerWheel<f64>,
    pub force_rmse: PerWheel<f64>,
    pub force_peak: PerWheel<f64>,
    pub force_mrmse_band: PerWheel<f64>,
    pub road_mrmse: PerWheel<f64>,
    pub road_rmse: PerWheel<f64>,
    pub road_peak: PerWheel<f64>,
    pub road_mrmse_band: PerWheel<f64>,
    /// MRMSE of the warp component of this estimator's force error.
    pub force_warp_mrmse: f64,
    pub seconds: f64,
}

/// Reference figures of a run: the warp reference (MRMSE of the true force warp alone).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunReference {
    pub warp_reference_n: f64,
}

/// Score `est` against the truth in `run`.
pub fn score(
    run: &Table,
    est: &crate::estimators::Estimates,
    settle_s: f64,
    cutoff_hz: f64,
    seconds: f64,
) -> Result<RunScores> {
    let t = run.column("t_s", "run")?;
    let fs = 1.0 / (t[1] - t[0]);
    let mut s = RunScores {
        seconds,
        ..Default::default()
    };
    let mut errors = Vec::new();
    for w in Wheel::ALL {
        let fz = run.column(&wheel_column("fz", w, "n"), "run")?;
        let road = run.column(&wheel_column("road", w, "m"), "run")?;
        let (ef, er) = (&est.fz_n[w], &est.road_m[w]);
        s.force_mrmse[w] = metrics::mrmse(t, fz, ef, settle_s);
        s.force_rmse[w] = metrics::rmse(t, fz, ef, settle_s);
        s.force_peak[w] = metrics::peak_error(t, fz, ef, settle_s);
        s.force_mrmse_band[w] = metrics::mrmse(
            t,
            &metrics::highpass_zero_phase(fz, cutoff_hz, fs),
            &metrics::highpass_zero_phase(ef, cutoff_hz, fs),
            settle_s,
        );
        s.road_mrmse[w] = metrics::mrmse(t, road, er, settle_s);
        s.road_rmse[w] = metrics::rmse(t, road, er, settle_s);
        s.road_peak[w] = metrics::peak_error(t, road, er, settle_s);
        s.road_mrmse_band[w] = metrics::mrmse(
            t,
            &metrics::highpass_zero_phase(road, cutoff_hz, fs),
            &metrics::highpass_zero_phase(er, cutoff_hz, fs),
            settle_s,
        );
        errors.push(fz.iter().zip(ef).map(|(a, b)| a - b).collect::<Vec<f64>>());
    }
    let warp = metrics::warp(&errors[0], &errors[1], &errors[2], &errors[3]);
    s.force_warp_mrmse = metrics::mrmse(t, &warp, &vec![0.0; warp.len()], settle_s);
    Ok(s)
}

/// The warp reference of a run.
pub fn reference(run: &Table, settle_s: f64) -> Result<RunReference> {
    let t = run.column("t_s", "run")?;
    let f = |w| run.column(&wheel_column("fz", w, "n"), "run");
    let warp = metrics::warp(f(Wheel::Lf)?, f(Wheel::Lr)?, f(Wheel::Rf)?, f(Wheel::Rr)?);
    Ok(RunReference {
        warp_reference_n: metrics::mrmse(t, &warp, &vec![0.0; warp.len()], settle_s),
    })
}

/// A loaded estimator.
pub enum Loaded {
    Dkf(DkfUi),
    Lstm(Box<LstmRunner>),
    Fusion(Box<crate::estimators::fusion::Fusion>),
    Wheelbase(Box<crate::estimators::wheelbase::WheelbaseReadout>),
    Missing(String),
}

impl EvalConfig {
    /// Read and validate.
    pub fn load(path: &Path) -> Result<EvalConfig> {
        let mut c: EvalConfig = crate::io::read_json(path)?;
        let place = path.display().to_string();
        if c.seeds.len() < 5 {
            return Err(Error::field(
                format!("{place}: field seeds"),
                format!(
                    "needs at least 5 seeds (CONVENTIONS.md), got {}",
                    c.seeds.len()
                ),
            ));
        }
        crate::error::check_real(&place, "settle_s", c.settle_s, 0.0, 3600.0)?;
        crate::error::check_positive(&place, "road_cutoff_hz", c.road_cutoff_hz, 1e4)?;
        if c.estimators.is_empty() {
            return Err(Error::field(
                format!("{place}: field estimators"),
                "needs at least one estimator",
            ));
        }
        for e in &c.estimators {
            if let Some(m) = &e.mode
                && m != "window"
                && m != "streaming"
            {
                return Err(Error::field(
                    format!("{place}: field estimators"),
                    format!("`{}`: mode must be window or streaming, got `{m}`", e.label),
                ));
            }
            if e.kind == EstimatorKind::Fusion
                && (e.config.is_none()
                    || e.checkpoint.is_some()
                    || e.mode.is_some()
                    || e.payload
                    || e.load_transfer)
            {
                return Err(Error::field(
                    format!("{place}: field estimators"),
                    format!(
                        "`{}`: a fusion takes its members and weights from its `config` (configs/fusion/*.json) and nothing else",
                        e.label
                    ),
                ));
            }
            if e.kind == EstimatorKind::Wheelbase
                && (e.checkpoint.is_none()
                    || e.config.is_some()
                    || e.mode.is_some()
                    || e.payload
                    || e.load_transfer)
            {
                return Err(Error::field(
                    format!("{place}: field estimators"),
                    format!(
                        "`{}`: a wheelbase read-out takes a `checkpoint` (a folder `roadsense fit` wrote) and nothing else",
                        e.label
                    ),
                ));
            }
            if (e.payload || e.load_transfer) && e.kind == EstimatorKind::DkfUi {
                return Err(Error::field(
                    format!("{place}: field estimators"),
                    format!(
                        "`{}`: `payload` is for LSTMs; a DKF-UI estimates the payload with \"estimate_payload\": true in its own config (configs/dkfui/payload.json)",
                        e.label
                    ),
                ));
            }
        }
        if c.estimators.iter().filter(|e| e.plot).count() > 4 {
            return Err(Error::field(
                format!("{place}: field estimators"),
                "at most four estimators can be marked `plot` (a panel shows truth and each)",
            ));
        }
        if c.cases.is_empty() {
            c.cases.push(Case {
                name: "nominal".into(),
                ..Case::default()
            });
        }
        Ok(c)
    }
}

/// Resolve `rel` against the folder of `base`.
pub fn beside(base: &Path, rel: &str) -> PathBuf {
    crate::io::normalize(&base.parent().unwrap_or(Path::new(".")).join(rel))
}

/// Load the estimators of a config (`checkpoint_override` replaces the first LSTM's).
pub fn load_estimators(
    config: &EvalConfig,
    path: &Path,
    checkpoint_override: Option<&Path>,
) -> Result<Vec<(String, Loaded)>> {
    let mut first_lstm = true;
    config
        .estimators
        .iter()
        .map(|e| {
            let dkf = || -> Result<DkfUi> {
                let (c, vehicle) = match &e.config {
                    Some(rel) => DkfUiConfig::load(&beside(path, rel))?,
                    None => (
                        DkfUiConfig::strongest(),
                        crate::vehicle::VehicleParams::paper_sedan(),
                    ),
                };
                Ok(DkfUi {
                    config: c,
                    vehicle,
                    noise: NoiseCase::None,
                    plant_is_linear: false,
                })
            };
            let loaded = match e.kind {
                EstimatorKind::DkfUi => Loaded::Dkf(dkf()?),
                EstimatorKind::Fusion => {
                    let file = beside(path, e.config.as_deref().unwrap_or_default());
                    Loaded::Fusion(Box::new(crate::estimators::fusion::Fusion::load(&file)?))
                }
                EstimatorKind::Wheelbase => {
                    let dir = beside(path, e.checkpoint.as_deref().unwrap_or_default());
                    if !dir.join(crate::estimators::wheelbase::MODEL_FILE).exists() && e.optional {
                        Loaded::Missing(format!("{}: no read-out at {}", e.label, dir.display()))
                    } else {
                        Loaded::Wheelbase(Box::new(
                            crate::estimators::wheelbase::WheelbaseReadout::load(&dir)?,
                        ))
                    }
                }
                EstimatorKind::Lstm => {
                    let dir = match (checkpoint_override, first_lstm) {
                        (Some(p), true) => p.to_path_buf(),
                        _ => beside(
                            path,
                            e.checkpoint.as_deref().unwrap_or("../../checkpoints/paper"),
                        ),
                    };
                    first_lstm = false;
                    if !crate::train::checkpoint::exists(&dir) && e.optional {
                        Loaded::Missing(format!("{}: no checkpoint at {}", e.label, dir.display()))
                    } else {
                        let mode = if e.mode.as_deref() == Some("streaming") {
                            LstmMode::Streaming
                        } else {
                            LstmMode::Window
                        };
                        let mut runner = LstmRunner::load(&dir, Backend::Flex, mode)?;
                        if e.payload {
                            runner.enable_payload(crate::vehicle::VehicleParams::paper_sedan())?;
                        }
                        if e.load_transfer {
                            runner.load_transfer = Some(
                                crate::estimators::dkf_ui::LoadTransfer::with_default_lowpass(
                                    crate::vehicle::VehicleParams::paper_sedan(),
                                ),
                            );
                        }
                        Loaded::Lstm(Box::new(runner))
                    }
                }
            };
            Ok((e.label.clone(), loaded))
        })
        .collect()
}

/// The simulation config of a case with a seed.
pub fn case_config(config: &EvalConfig, path: &Path, case: &Case, seed: u64) -> Result<SimConfig> {
    let file = beside(path, case.scenario.as_deref().unwrap_or(&config.scenario));
    let mut sim = SimConfig::load(&file)?;
    sim.seed = seed;
    // Checked against the scenario: a score needs samples after settling, and the band
    // limit must lie below the Nyquist frequency.
    let place = path.display().to_string();
    if config.settle_s >= sim.duration_s {
        return Err(Error::field(
            format!("{place}: field settle_s"),
            format!(
                "is {} s, but the runs of {} last {} s: nothing would be scored",
                config.settle_s,
                file.display(),
                sim.duration_s
            ),
        ));
    }
    if config.road_cutoff_hz >= 0.5 * sim.sample_rate_hz {
        return Err(Error::field(
            format!("{place}: field road_cutoff_hz"),
            format!(
                "is {} Hz, at or above the Nyquist frequency {} Hz of {}",
                config.road_cutoff_hz,
                0.5 * sim.sample_rate_hz,
                file.display()
            ),
        ));
    }
    if let Some(n) = case.noise {
        sim.noise = n;
    }
    if let Some(scale) = case.noise_scale {
        crate::error::check_real(
            &format!("{}: case `{}`", file.display(), case.name),
            "noise_scale",
            scale,
            0.0,
            100.0,
        )?;
        sim.noise_scale = Some(scale);
    }
    if !case.noise_channel_scale.is_empty() {
        sim.noise_channel_scale = case.noise_channel_scale.clone();
    }
    if let crate::sim::VehicleSource::Inline(p) = &mut sim.vehicle {
        let nominal = p.sprung_mass_kg;
        if let Some(s) = case.sprung_mass_scale {
            p.sprung_mass_kg *= s;
            if let Some(n) = &mut p.nonlinear {
                n.design_sprung_mass_kg.get_or_insert(nominal);
            }
        }
        if let Some(s) = case.tire_stiffness_scale {
            p.front.tire_stiffness_npm *= s;
            p.rear.tire_stiffness_npm *= s;
        }
        if let Some(s) = case.roll_inertia_scale {
            p.roll_inertia_kgm2 *= s;
        }
    }
    Ok(sim)
}

/// Simulate one run of a case.
pub fn simulate_case(sim: &SimConfig) -> Result<Table> {
    let road = sim::road_for(sim, None)?;
    sim::simulate(sim, &road)
}

/// Run one estimator on a run, timed.
pub fn run_estimator(
    est: &mut Loaded,
    run: &Table,
    sim: &SimConfig,
    settle_s: f64,
    cutoff: f64,
) -> Result<Option<(RunScores, crate::estimators::Estimates)>> {
    let start = std::time::Instant::now();
    let estimates = match est {
        Loaded::Dkf(d) => {
            d.noise = sim.noise;
            d.plant_is_linear = sim.plant == crate::sim::PlantKind::Linear;
            d.estimate(run, "evaluation run")?
        }
        Loaded::Lstm(l) => l.estimate(run, "evaluation run")?,
        Loaded::Wheelbase(w) => w.estimate(run, "evaluation run")?,
        Loaded::Fusion(f) => {
            f.dkf.noise = sim.noise;
            f.dkf.plant_is_linear = sim.plant == crate::sim::PlantKind::Linear;
            f.estimate(run, "evaluation run")?
        }
        Loaded::Missing(_) => return Ok(None),
    };
    let seconds = start.elapsed().as_secs_f64();
    Ok(Some((
        score(run, &estimates, settle_s, cutoff, seconds)?,
        estimates,
    )))
}

/// Mean and (sample) standard deviation.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let s = if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (m, s)
}

/// Run a whole evaluation; `progress(done, total)` after each run. Runs are independent and
/// evaluated in parallel (each worker loads its own estimators; inference uses no randomness).
pub fn evaluate(
    config: &EvalConfig,
    path: &Path,
    checkpoint_override: Option<&Path>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<EvalResult> {
    use rayon::prelude::*;
    let probe = load_estimators(config, path, checkpoint_override)?;
    let notes: Vec<String> = probe
        .iter()
        .filter_map(|(_, l)| {
            if let Loaded::Missing(m) = l {
                Some(format!("skipped {m}"))
            } else {
                None
            }
        })
        .collect();
    let labels: Vec<String> = probe.into_iter().map(|(l, _)| l).collect();
    let plotted = plotted(config);
    let jobs: Vec<(usize, u64)> = (0..config.cases.len())
        .flat_map(|c| config.seeds.iter().map(move |s| (c, *s)))
        .collect();
    // Progress counts estimator runs, so a bar moves within a run of many estimators.
    let total = jobs.len() * labels.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let run_one = |&(c, seed): &(usize, u64)| -> Result<Job> {
        let on_estimator = || {
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1,
                total,
            )
        };
        evaluate_run(
            config,
            path,
            checkpoint_override,
            &plotted,
            (c, seed),
            &on_estimator,
        )
    };
    let results: Vec<Result<Job>> = jobs.par_iter().map(run_one).collect();
    let mut cases: Vec<CaseResult> = config
        .cases
        .iter()
        .map(|c| CaseResult {
            name: c.name.clone(),
            seeds: config.seeds.clone(),
            scores: vec![Vec::new(); labels.len()],
            references: Vec::new(),
        })
        .collect();
    let mut samples = Vec::new();
    for r in results {
        let (c, reference, scores, s) = r?;
        samples.extend(s);
        cases[c].references.push(reference);
        for (e, s) in scores.into_iter().enumerate() {
            if let Some(s) = s {
                cases[c].scores[e].push(s);
            }
        }
    }
    Ok(EvalResult {
        labels,
        notes,
        cases,
        machine: crate::bench::Machine::current(),
        settle_s: config.settle_s,
        road_cutoff_hz: config.road_cutoff_hz,
        plotted,
        samples,
    })
}

/// One run's result: its case, reference, every estimator's scores (none where one does not
/// apply) and, for the first seed of a case, what its plots need.
type Job = (usize, RunReference, Vec<Option<RunScores>>, Option<Sample>);

/// Case `c` at road seed `seed`: simulated, scored by every estimator (each worker loads its
/// own), `on_estimator()` after each.
fn evaluate_run(
    config: &EvalConfig,
    path: &Path,
    checkpoint_override: Option<&Path>,
    plotted: &[usize],
    (c, seed): (usize, u64),
    on_estimator: &dyn Fn(),
) -> Result<Job> {
    let mut estimators = load_estimators(config, path, checkpoint_override)?;
    let sim = case_config(config, path, &config.cases[c], seed)?;
    let run = simulate_case(&sim).map_err(|e| {
        Error::Invalid(format!(
            "{}: case `{}`, seed {seed}: {e}",
            path.display(),
            config.cases[c].name
        ))
    })?;
    let reference = reference(&run, config.settle_s)?;
    let mut scores = Vec::with_capacity(estimators.len());
    // The first seed of each case is kept for its plots.
    let keep = seed == config.seeds[0];
    let mut kept = Vec::new();
    for (e, (label, est)) in estimators.iter_mut().enumerate() {
        let r = run_estimator(est, &run, &sim, config.settle_s, config.road_cutoff_hz)?;
        if keep
            && plotted.contains(&e)
            && let Some((_, estimates)) = &r
        {
            kept.push((label.clone(), estimates.clone()));
        }
        scores.push(r.map(|(s, _)| s));
        on_estimator();
    }
    let sample = if keep {
        Some(Sample {
            case: config.cases[c].name.clone(),
            road: sim::road_for(&sim, None)?,
            run,
            estimates: kept,
        })
    } else {
        None
    };
    Ok((c, reference, scores, sample))
}

/// The estimators (indices in config order) a report plots: those marked `plot`, or the
/// first three when none is.
pub fn plotted(config: &EvalConfig) -> Vec<usize> {
    let marked: Vec<usize> = (0..config.estimators.len())
        .filter(|&e| config.estimators[e].plot)
        .collect();
    if marked.is_empty() {
        (0..config.estimators.len().min(3)).collect()
    } else {
        marked
    }
}

/// The first run of a case with the plotted estimators' estimates (for the plots).
#[derive(Debug, Clone)]
pub struct Sample {
    /// The case's name.
    pub case: String,
    pub road: crate::road::RoadProfile,
    pub run: Table,
    pub estimates: Vec<(String, crate::estimators::Estimates)>,
}

/// All scores of one case.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub name: String,
    pub seeds: Vec<u64>,
    /// Per estimator (in config order), per seed.
    pub scores: Vec<Vec<RunScores>>,
    pub references: Vec<RunReference>,
}

impl CaseResult {
    /// The warp reference's mean and standard deviation over the case's seeds, N.
    pub fn warp_reference(&self) -> (f64, f64) {
        let values: Vec<f64> = self.references.iter().map(|r| r.warp_reference_n).collect();
        mean_std(&values)
    }
}

/// A whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalResult {
    pub labels: Vec<String>,
    pub notes: Vec<String>,
    pub cases: Vec<CaseResult>,
    pub machine: crate::bench::Machine,
    pub settle_s: f64,
    pub road_cutoff_hz: f64,
    /// The estimators the plots show (indices into `labels`).
    pub plotted: Vec<usize>,
    /// The first run of each case with the plotted estimators' estimates.
    #[serde(skip)]
    pub samples: Vec<super::run::Sample>,
}
