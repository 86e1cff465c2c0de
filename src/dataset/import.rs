//! Importing a logged CSV (CarSim, a test car) into the dataset format, through a mapping
//! file that names each roadsense column's source column and its unit conversion.

use super::config::{DataConfig, InputSet, SplitMode};
use super::generate::{finish, run_data};
use super::store::{ImportSource, Manifest, Normalization, RunEntry, Split, sha256_hex};
use super::{input_names, output_names};
use crate::error::{Error, Result};
use crate::io::{Table, read_json, write_atomic};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Where one roadsense column comes from: `value = source·scale + offset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColumnMap {
    /// Column name in the log.
    pub column: String,
    /// Factor to roadsense's unit (e.g. 0.001 for mm → m); default 1.
    #[serde(default = "one")]
    pub scale: f64,
    /// Offset added after scaling, in roadsense's unit; default 0.
    #[serde(default)]
    pub offset: f64,
}

fn one() -> f64 {
    1.0
}

/// A mapping file (`configs/import/*.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImportMapping {
    /// Input set the dataset provides.
    pub input_set: InputSet,
    /// The log's time column (converted to s).
    pub time: ColumnMap,
    /// Every input of the set and the eight outputs, by roadsense name.
    pub columns: BTreeMap<String, ColumnMap>,
    /// Window length; default 120.
    #[serde(default = "crate::dataset::config::default_window")]
    pub window: usize,
    /// Stride; default 1.
    #[serde(default = "crate::dataset::config::default_one")]
    pub stride: usize,
    /// Decimation; default 1.
    #[serde(default = "crate::dataset::config::default_one")]
    pub decimation: usize,
}

/// Import `csv` with `mapping` into a one-run dataset at `dir` (split `split`).
pub fn import(csv: &Path, mapping_path: &Path, dir: &Path, split: Split) -> Result<Manifest> {
    let mapping: ImportMapping = read_json(mapping_path)?;
    let place = mapping_path.display().to_string();
    let needed = mapping.validate(&place)?;
    let log = Table::read_csv(csv)?;
    let source = csv.display().to_string();
    let fetch = |m: &ColumnMap, target: &str| mapped_column(&log, csv, &place, m, target);
    let t = fetch(&mapping.time, "time")?;
    // Two rows at least: the time step comes from the first two.
    if t.len() < mapping.window.saturating_mul(mapping.decimation).max(2) {
        return Err(Error::Invalid(format!(
            "{source}: {} rows, fewer than one window (and the two a time step needs)",
            t.len()
        )));
    }
    let dt = uniform_time_step(&t, csv)?;
    let mut table = Table::new();
    for name in &needed {
        table.push(name.clone(), fetch(&mapping.columns[name], name)?);
    }
    let sample_rate_hz = 1.0 / dt;
    let data = run_data(
        &table,
        &input_names(mapping.input_set),
        mapping.decimation,
        sample_rate_hz,
        &source,
    )?;
    let bytes = data.to_bytes();
    let file = "runs/run_00000.bin".to_string();
    let run = RunEntry {
        file: file.clone(),
        sha256: sha256_hex(&bytes),
        samples: data.samples,
        scenario: "import".into(),
        seed: 0,
        speed_kmh: 0.0,
        parameter_scales: [1.0; 6],
        split,
    };
    write_atomic(&dir.join(&file), &bytes)?;
    let import = ImportSource {
        csv: source.clone(),
        csv_sha256: sha256_hex(&std::fs::read(csv).map_err(|e| Error::io(csv, e))?),
        mapping: place.clone(),
        mapping_sha256: sha256_hex(
            &std::fs::read(mapping_path).map_err(|e| Error::io(mapping_path, e))?,
        ),
    };
    let manifest = imported_manifest(&mapping, sample_rate_hz, &data, run, import);
    finish(dir, manifest, vec![data])
}

impl ImportMapping {
    /// Every input of the set and every output mapped, nothing else; window, stride and
    /// decimation at least 1. Returns the roadsense names needed, inputs then outputs.
    fn validate(&self, place: &str) -> Result<Vec<String>> {
        let needed: Vec<String> = input_names(self.input_set)
            .into_iter()
            .chain(output_names())
            .collect();
        for name in &needed {
            if !self.columns.contains_key(name) {
                return Err(Error::field(
                    format!("{place}: field columns"),
                    format!("has no entry for `{name}`"),
                ));
            }
        }
        for name in self.columns.keys() {
            if !needed.contains(name) {
                return Err(Error::field(
                    format!("{place}: field columns"),
                    format!(
                        "`{name}` is not an input of set {:?} or an output",
                        self.input_set
                    ),
                ));
            }
        }
        for (field, value) in [
            ("window", self.window),
            ("stride", self.stride),
            ("decimation", self.decimation),
        ] {
            if value == 0 {
                return Err(Error::field(
                    format!("{place}: field {field}"),
                    "must be at least 1",
                ));
            }
        }
        Ok(needed)
    }
}

/// The log's column that `m` names, scaled and offset into roadsense's units; an error
/// naming the mapping (`place`) and target, or the CSV line of a value that is not finite.
fn mapped_column(
    log: &Table,
    csv: &Path,
    place: &str,
    m: &ColumnMap,
    target: &str,
) -> Result<Vec<f64>> {
    let col = log.get(&m.column).ok_or_else(|| {
        Error::Invalid(format!(
            "{place}: `{target}` maps to column `{}`, which {} does not have (it has: {})",
            m.column,
            csv.display(),
            log.names().join(", ")
        ))
    })?;
    let values: Vec<f64> = col.iter().map(|v| v * m.scale + m.offset).collect();
    // A value that overflows the scaling (1e300 × 1000) would be stored as inf.
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::line(
            csv,
            k + 2,
            format!(
                "column `{}` ({target}): {} × scale {} + offset {} is not a finite number",
                m.column, col[k], m.scale, m.offset
            ),
        ));
    }
    Ok(values)
}

/// The time step of `t` (s), which must be positive and the same between every two rows
/// (to 1e-6 of itself); an error names the CSV line where it is not.
fn uniform_time_step(t: &[f64], csv: &Path) -> Result<f64> {
    let dt = t[1] - t[0];
    for (i, w) in t.windows(2).enumerate() {
        if !(dt > 0.0 && ((w[1] - w[0]) - dt).abs() <= 1e-6 * dt.abs().max(1e-12)) {
            return Err(Error::line(
                csv,
                i + 3,
                format!(
                    "time step {} s differs from the first step {dt} s: gaps or uneven sampling",
                    w[1] - w[0]
                ),
            ));
        }
    }
    Ok(dt)
}

/// The manifest of a one-run imported dataset.
fn imported_manifest(
    mapping: &ImportMapping,
    sample_rate_hz: f64,
    data: &crate::dataset::RunData,
    run: RunEntry,
    import: ImportSource,
) -> Manifest {
    let config = DataConfig {
        input_set: mapping.input_set,
        window: mapping.window,
        stride: mapping.stride,
        decimation: mapping.decimation,
        sample_rate_hz,
        scenarios: vec![],
        validation_fraction: 0.0,
        test_fraction: 0.0,
        split: SplitMode::ByRun,
        seed: 0,
    };
    Manifest {
        roadsense_version: crate::VERSION.into(),
        git_revision: crate::GIT_REVISION.into(),
        config,
        input_names: input_names(mapping.input_set),
        output_names: output_names(),
        sample_rate_hz,
        normalization: Normalization::of(&[data]),
        runs: vec![run],
        train_windows: 0,
        validation_windows: 0,
        test_windows: 0,
        import: Some(import),
    }
}
