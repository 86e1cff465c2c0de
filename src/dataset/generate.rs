//! Generating a dataset from the plant: runs in parallel (rayon), each written atomically
//! with a small sidecar so an interrupted job resumes, the manifest written last.

use super::config::{DataConfig, Scenario};
use super::store::{
    Dataset, Manifest, Normalization, RunData, RunEntry, Split, sha256_hex, write_manifest,
};
use super::{input_names, output_names};
use crate::error::{Error, Result};
use crate::io::{Table, read_json, to_json_bytes, write_atomic};
use crate::sim::{self, SimConfig, SpeedPoint, VehicleSource};
use crate::vehicle::VehicleParams;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::seeds::{plan_run_seed, plan_split_order, plan_uniform as uniform};

/// One planned run: its simulation config and bookkeeping.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PlannedRun {
    pub index: usize,
    pub scenario: String,
    pub seed: u64,
    pub speed_kmh: f64,
    pub parameter_scales: [f64; 6],
    pub split: Split,
    pub sim: SimConfig,
}

/// The runs a config asks for, with seeds, parameter draws and splits, in order.
pub fn plan(config: &DataConfig) -> Result<Vec<PlannedRun>> {
    let total = config.total_runs();
    let order = plan_split_order(config.seed, total);
    let n_test = (total as f64 * config.test_fraction).round() as usize;
    let n_val = (total as f64 * config.validation_fraction).round() as usize;
    let mut split = vec![Split::Train; total];
    for (rank, &i) in order.iter().enumerate() {
        split[i] = if rank < n_test {
            Split::Test
        } else if rank < n_test + n_val {
            Split::Validation
        } else {
            Split::Train
        };
    }
    let mut runs = Vec::with_capacity(total);
    let mut index = 0;
    for scenario in &config.scenarios {
        for _ in 0..scenario.runs {
            let (seed, mut state) = plan_run_seed(config.seed, index);
            runs.push(plan_run(
                config,
                scenario,
                index,
                seed,
                &mut state,
                split[index],
            )?);
            index += 1;
        }
    }
    Ok(runs)
}

fn plan_run(
    config: &DataConfig,
    s: &Scenario,
    index: usize,
    seed: u64,
    state: &mut u64,
    split: Split,
) -> Result<PlannedRun> {
    let speed_kmh = match (s.speed_kmh, s.speed_range_kmh, &s.speed_profile) {
        (Some(v), _, _) => v,
        (_, Some([lo, hi]), _) => lo + (hi - lo) * uniform(state),
        (_, _, Some(p)) => p[0].speed_kmh,
        _ => unreachable!("validated"),
    };
    let r = &s.randomize;
    let mut draw = |f: f64| 1.0 + f * (2.0 * uniform(state) - 1.0);
    let scales = [
        draw(r.sprung_mass_fraction),
        draw(r.roll_inertia_fraction),
        draw(r.pitch_inertia_fraction),
        draw(r.tire_stiffness_fraction),
        draw(r.spring_stiffness_fraction),
        draw(r.damping_fraction),
    ];
    let mut vehicle = match &s.vehicle {
        Some(VehicleSource::Inline(p)) => (**p).clone(),
        Some(VehicleSource::Path(p)) => {
            return Err(Error::Invalid(format!("vehicle {p} was not resolved")));
        }
        None => VehicleParams::paper_sedan(),
    };
    let nominal_mass = vehicle.sprung_mass_kg;
    vehicle.sprung_mass_kg *= scales[0];
    vehicle.roll_inertia_kgm2 *= scales[1];
    vehicle.pitch_inertia_kgm2 *= scales[2];
    for axle in [&mut vehicle.front, &mut vehicle.rear] {
        axle.tire_stiffness_npm *= scales[3];
        axle.spring_stiffness_npm *= scales[4];
        axle.damping_nspm *= scales[5];
    }
    if let Some(n) = &mut vehicle.nonlinear {
        // The springs keep their design preload: a heavier car sits lower.
        n.design_sprung_mass_kg.get_or_insert(nominal_mass);
        for d in [&mut n.front_damper, &mut n.rear_damper]
            .into_iter()
            .flatten()
        {
            d.bump_nspm *= scales[5];
            d.rebound_nspm *= scales[5];
        }
    }
    let (speed, profile) = match &s.speed_profile {
        Some(p) => (None, Some(p.clone())),
        None => (Some(speed_kmh), None::<Vec<SpeedPoint>>),
    };
    let sim = SimConfig {
        duration_s: s.duration_s,
        sample_rate_hz: config.sample_rate_hz,
        speed_kmh: speed,
        speed_profile: profile,
        road: s.road.clone(),
        vehicle: VehicleSource::Inline(Box::new(vehicle)),
        plant: s.plant,
        noise: s.noise,
        noise_scale: None,
        noise_channel_scale: Default::default(),
        sensors: Default::default(),
        seed,
    };
    Ok(PlannedRun {
        index,
        scenario: s.name.clone(),
        seed,
        speed_kmh,
        parameter_scales: scales,
        split,
        sim,
    })
}

/// Turn a run table into dataset arrays: the input set's columns (anti-aliased by a causal
/// second-order Butterworth low-pass at 0.4× the window rate when decimating) and the outputs.
pub fn run_data(
    table: &Table,
    names_in: &[String],
    decimation: usize,
    sample_rate_hz: f64,
    source: &str,
) -> Result<RunData> {
    let names_out = output_names();
    let n = table.rows();
    let mut columns: Vec<Vec<f64>> = Vec::with_capacity(names_in.len());
    for name in names_in {
        let col = table.column(name, source)?;
        columns.push(crate::signal::anti_alias(col, decimation, sample_rate_hz));
    }
    let outs: Vec<&[f64]> = names_out
        .iter()
        .map(|c| table.column(c, source))
        .collect::<Result<_>>()?;
    let mut inputs = Vec::with_capacity(n * names_in.len());
    let mut outputs = Vec::with_capacity(n * names_out.len());
    for k in 0..n {
        inputs.extend(columns.iter().map(|c| c[k] as f32));
        outputs.extend(outs.iter().map(|c| c[k] as f32));
    }
    Ok(RunData {
        samples: n,
        n_inputs: names_in.len(),
        n_outputs: names_out.len(),
        inputs,
        outputs,
    })
}

#[derive(Serialize, Deserialize)]
struct RunSidecar {
    sha256: String,
    plan: PlannedRun,
}

/// Refuse to generate into `dir` over a dataset another config made (a finished one's
/// manifest, an import, or the run sidecars of an unfinished one): the same config resumes,
/// anything else would replace data already saved. `dir` need not exist.
pub fn check_target(config: &DataConfig, dir: &Path) -> Result<()> {
    let refuse = |why: String| {
        Err(Error::Invalid(format!(
            "{}: {why}; choose another folder, or --force to replace it (nothing was changed)",
            dir.display()
        )))
    };
    let manifest = dir.join("manifest.json");
    if manifest.exists() {
        return match read_json::<Manifest>(&manifest) {
            Ok(m) if m.import.is_some() => refuse("it holds an imported log".into()),
            Ok(m) if m.config != *config => refuse("a dataset of another config is there".into()),
            Ok(_) => Ok(()),
            Err(e) => refuse(format!("its manifest cannot be read ({e})")),
        };
    }
    let Ok(entries) = std::fs::read_dir(dir.join("runs")) else {
        return Ok(());
    };
    let plans = plan(config)?;
    for e in entries.flatten() {
        let path = e.path();
        if path.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let same = read_json::<RunSidecar>(&path)
            .is_ok_and(|s| plans.get(s.plan.index).is_some_and(|p| *p == s.plan));
        if !same {
            return refuse(format!(
                "{} belongs to another config's unfinished dataset",
                path.display()
            ));
        }
    }
    Ok(())
}

/// Generate (or resume) the dataset of `config` into `dir`. `progress(done, total)` is
/// called as runs finish (from worker threads). Runs already written with a matching plan
/// and checksum are kept.
pub fn generate(
    config: &DataConfig,
    dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest> {
    let runs = plan(config)?;
    let names_in = input_names(config.input_set);
    let runs_dir = dir.join("runs");
    std::fs::create_dir_all(&runs_dir).map_err(|e| Error::io(&runs_dir, e))?;
    crate::io::remove_stale_temporaries(dir);
    crate::io::remove_stale_temporaries(&runs_dir);
    let total = runs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<(RunEntry, RunData)>> = runs
        .par_iter()
        .map(|p| {
            let file = format!("runs/run_{:05}.bin", p.index);
            let bin = dir.join(&file);
            let side = bin.with_extension("json");
            if let Ok(old) = read_json::<RunSidecar>(&side)
                && old.plan == *p
                && let Ok(bytes) = std::fs::read(&bin)
                && sha256_hex(&bytes) == old.sha256
            {
                let data = RunData::from_bytes(&bytes, &bin)?;
                progress(
                    done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1,
                    total,
                );
                return Ok((entry(p, file, old.sha256, data.samples), data));
            }
            let at = |e: Error| {
                Error::Invalid(format!(
                    "run {} (scenario {}, seed {}, {:.1} km/h, parameter scales {:?}): {e}",
                    p.index, p.scenario, p.seed, p.speed_kmh, p.parameter_scales
                ))
            };
            let road = sim::road_for(&p.sim, None).map_err(at)?;
            let table = sim::simulate(&p.sim, &road).map_err(at)?;
            let data = run_data(
                &table,
                &names_in,
                config.decimation,
                config.sample_rate_hz,
                &file,
            )?;
            let bytes = data.to_bytes();
            let sha = sha256_hex(&bytes);
            write_atomic(&bin, &bytes)?;
            write_atomic(
                &side,
                &to_json_bytes(&RunSidecar {
                    sha256: sha.clone(),
                    plan: p.clone(),
                }),
            )?;
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1,
                total,
            );
            Ok((entry(p, file, sha, data.samples), data))
        })
        .collect();
    let mut entries = Vec::with_capacity(total);
    let mut datas = Vec::with_capacity(total);
    for r in results {
        let (e, d) = r?;
        entries.push(e);
        datas.push(d);
    }
    let train: Vec<&RunData> = entries
        .iter()
        .zip(&datas)
        .filter(|(e, _)| e.split == Split::Train)
        .map(|(_, d)| d)
        .collect();
    if train.is_empty() {
        return Err(Error::Invalid(
            "the split leaves no training run: add runs or lower the fractions".into(),
        ));
    }
    let manifest = Manifest {
        roadsense_version: crate::VERSION.into(),
        git_revision: crate::GIT_REVISION.into(),
        config: config.clone(),
        input_names: names_in,
        output_names: output_names(),
        sample_rate_hz: config.sample_rate_hz,
        normalization: Normalization::of(&train),
        runs: entries,
        train_windows: 0,
        validation_windows: 0,
        test_windows: 0,
        import: None,
    };
    finish(dir, manifest, datas)
}

/// Count the windows, write the manifest, return it.
pub fn finish(dir: &Path, manifest: Manifest, runs: Vec<RunData>) -> Result<Manifest> {
    let mut dataset = Dataset { manifest, runs };
    dataset.manifest.train_windows = dataset.windows(Split::Train).len();
    dataset.manifest.validation_windows = dataset.windows(Split::Validation).len();
    dataset.manifest.test_windows = dataset.windows(Split::Test).len();
    write_manifest(dir, &dataset.manifest)?;
    Ok(dataset.manifest)
}

fn entry(p: &PlannedRun, file: String, sha256: String, samples: usize) -> RunEntry {
    RunEntry {
        file,
        sha256,
        samples,
        scenario: p.scenario.clone(),
        seed: p.seed,
        speed_kmh: p.speed_kmh,
        parameter_scales: p.parameter_scales,
        split: p.split,
    }
}
