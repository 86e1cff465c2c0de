//! Evaluation results and their tables: `table6.csv` (rows estimator × quantity × wheel;
//! columns mrmse, rmse, peak, mrmse_band with standard deviations over seeds), `cases.csv`
//! for studies with several cases, and a markdown report laid out like the paper's Table 6
//! with the paper's numbers beside ours, the warp reference, timings and Eq. 35.

use super::run::{RunReference, RunScores, mean_std};
use serde::Serialize;

/// The paper's Table 6 (C-class road, 60 km/h): (force N, road m) per wheel lf, lr, rf, rr.
pub const PAPER_LSTM: [(f64, f64); 4] = [
    (263.08, 0.00475),
    (239.05, 0.00459),
    (236.03, 0.00491),
    (225.46, 0.00468),
];
/// The paper's DKF-UI row.
pub const PAPER_DKF: [(f64, f64); 4] = [
    (913.19, 0.00860),
    (942.92, 0.00863),
    (867.86, 0.00549),
    (791.86, 0.00551),
];

const WHEELS: [&str; 4] = ["lf", "lr", "rf", "rr"];

/// All scores of one case.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub name: String,
    pub seeds: Vec<u64>,
    /// Per estimator (in config order), per seed.
    pub scores: Vec<Vec<RunScores>>,
    pub references: Vec<RunReference>,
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
    /// The first nominal run with its estimates, for the plots.
    #[serde(skip)]
    pub sample: Option<super::run::Sample>,
}

/// Write the plots of an evaluation into `dir`; returns the file names.
pub fn plots(result: &EvalResult, dir: &std::path::Path) -> crate::Result<Vec<String>> {
    use crate::report as plot;
    let mut files = Vec::new();
    if let Some(s) = &result.sample {
        plot::road_and_psd(&s.road, &dir.join("road_psd.png"))?;
        plot::estimates_vs_truth(&s.run, &s.estimates, true, &dir.join("estimates_force.png"))?;
        plot::estimates_vs_truth(&s.run, &s.estimates, false, &dir.join("estimates_road.png"))?;
        plot::rmse_k(&s.run, &s.estimates, &dir.join("rmse_k.png"))?;
        files.extend(
            [
                "road_psd.png",
                "estimates_force.png",
                "estimates_road.png",
                "rmse_k.png",
            ]
            .map(String::from),
        );
    }
    if result.cases.len() > 1 {
        let nominal = &result.cases[0];
        let present: Vec<usize> = (0..result.labels.len())
            .filter(|e| !nominal.scores[*e].is_empty())
            .collect();
        let names: Vec<String> = result.cases[1..].iter().map(|c| c.name.clone()).collect();
        let labels: Vec<String> = present.iter().map(|e| result.labels[*e].clone()).collect();
        let rel = |f: &dyn Fn(&RunScores) -> f64| -> Vec<Vec<f64>> {
            result.cases[1..]
                .iter()
                .map(|c| {
                    present
                        .iter()
                        .map(|&e| {
                            super::metrics::relative_error_percent(
                                stat(&c.scores[e], f).0,
                                stat(&nominal.scores[e], f).0,
                            )
                        })
                        .collect()
                })
                .collect()
        };
        let panels = [
            (
                "LF normal force: relative error to nominal (Eq. 35)",
                rel(&|r| r.force_mrmse[0]),
            ),
            (
                "LF road (band-limited): relative error to nominal (Eq. 35)",
                rel(&|r| r.road_mrmse_band[0]),
            ),
        ];
        plot::relative_error_bars(&names, &labels, &panels, &dir.join("relative_error.png"))?;
        files.push("relative_error.png".into());
    }
    Ok(files)
}

fn stat(runs: &[RunScores], f: impl Fn(&RunScores) -> f64) -> (f64, f64) {
    mean_std(&runs.iter().map(f).collect::<Vec<_>>())
}

/// The table6.csv text for one case (`case` column included when `with_case`). Written
/// by the `csv` crate, so labels with commas (most of ours) are quoted as RFC 4180 says.
pub fn csv(result: &EvalResult, cases: &[&CaseResult], with_case: bool) -> String {
    let mut w = csv::WriterBuilder::new()
        .flexible(false)
        .from_writer(Vec::new());
    let mut header = Vec::new();
    if with_case {
        header.push("case");
    }
    header.extend([
        "estimator",
        "quantity",
        "wheel",
        "mrmse",
        "mrmse_std",
        "rmse",
        "peak",
        "mrmse_band",
        "mrmse_band_std",
        "unit",
    ]);
    // Writing to a Vec cannot fail.
    w.write_record(&header).expect("csv into memory");
    for case in cases {
        for (e, label) in result.labels.iter().enumerate() {
            let runs = &case.scores[e];
            if runs.is_empty() {
                continue;
            }
            for (q, unit) in [("force", "N"), ("road", "m")] {
                for (i, w_name) in WHEELS.iter().enumerate() {
                    let pick = |f: fn(&RunScores) -> [f64; 4]| stat(runs, move |r| f(r)[i]);
                    let (m, ms, r, p, b, bs) = if q == "force" {
                        let (m, ms) = pick(|r| r.force_mrmse);
                        let (b, bs) = pick(|r| r.force_mrmse_band);
                        (
                            m,
                            ms,
                            pick(|r| r.force_rmse).0,
                            pick(|r| r.force_peak).0,
                            b,
                            bs,
                        )
                    } else {
                        let (m, ms) = pick(|r| r.road_mrmse);
                        let (b, bs) = pick(|r| r.road_mrmse_band);
                        (
                            m,
                            ms,
                            pick(|r| r.road_rmse).0,
                            pick(|r| r.road_peak).0,
                            b,
                            bs,
                        )
                    };
                    let mut record = Vec::new();
                    if with_case {
                        record.push(case.name.clone());
                    }
                    record.extend([label.clone(), q.to_string(), w_name.to_string()]);
                    record.extend([m, ms, r, p, b, bs].iter().map(|v| v.to_string()));
                    record.push(unit.to_string());
                    w.write_record(&record).expect("csv into memory");
                }
            }
        }
    }
    String::from_utf8(w.into_inner().expect("csv into memory")).expect("utf-8 labels")
}

/// The markdown report.
pub fn markdown(result: &EvalResult, title: &str, command: &str) -> String {
    let mut s = format!(
        "# {title}\n\nMade by `{command}` (roadsense {} at {}, {} on {} with {} cores).\n\n",
        crate::VERSION,
        crate::GIT_REVISION,
        crate::bench::utc_date(),
        result.machine.cpu_model,
        result.machine.cores
    );
    s.push_str(&format!(
        "MRMSE = mean of RMSE(k) (paper Eq. 34: the RMSE of samples 1..k, so the start of the run weighs in until its end) over t ≥ {} s; *RMSE t ≥ settle* = the plain RMSE of the samples after it; *band* = both truth and estimate high-passed (zero-phase Butterworth, 2nd order, {} Hz) first — what body sensors can see (CONVENTIONS.md). Mean ± standard deviation over the seeds listed. Forces in N, roads in mm.\n\n",
        result.settle_s, result.road_cutoff_hz
    ));
    for n in &result.notes {
        s.push_str(&format!("> {n}\n\n"));
    }
    for case in &result.cases {
        s.push_str(&format!("## {}\n\nSeeds: {:?}.\n\n", case.name, case.seeds));
        let (wr, wrs) = mean_std(
            &case
                .references
                .iter()
                .map(|r| r.warp_reference_n)
                .collect::<Vec<_>>(),
        );
        s.push_str(&format!(
            "Warp reference (an estimator exact but for the force warp (lf − lr − rf + rr)/4 would score this on every wheel): **{wr:.1} ± {wrs:.1} N**.\n\n"
        ));
        s.push_str(&format!(
            "| estimator | wheel | force MRMSE | force band | force RMSE t ≥ {} s | road MRMSE (raw) | road band | warp share of force error |\n|---|---|---|---|---|---|---|---|\n",
            result.settle_s
        ));
        for (e, label) in result.labels.iter().enumerate() {
            let runs = &case.scores[e];
            if runs.is_empty() {
                continue;
            }
            let warp = stat(runs, |r| r.force_warp_mrmse).0;
            for (i, w) in WHEELS.iter().enumerate() {
                let f = stat(runs, |r| r.force_mrmse[i]);
                let fb = stat(runs, |r| r.force_mrmse_band[i]);
                let fr = stat(runs, |r| r.force_rmse[i]);
                let r = stat(runs, |r| r.road_mrmse[i]);
                let rb = stat(runs, |r| r.road_mrmse_band[i]);
                s.push_str(&format!(
                    "| {label} | {} | {:.1} ± {:.1} | {:.1} ± {:.1} | {:.1} ± {:.1} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.0} % |\n",
                    w.to_uppercase(), f.0, f.1, fb.0, fb.1, fr.0, fr.1, r.0 * 1e3, r.1 * 1e3, rb.0 * 1e3, rb.1 * 1e3, 100.0 * warp / f.0
                ));
            }
        }
        s.push_str("\nThe paper's Table 6 (CarSim; raw MRMSE):\n\n| wheel | LSTM force | LSTM road | DKF-UI force | DKF-UI road |\n|---|---|---|---|---|\n");
        for (i, w) in WHEELS.iter().enumerate() {
            s.push_str(&format!(
                "| {} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
                w.to_uppercase(),
                PAPER_LSTM[i].0,
                PAPER_LSTM[i].1 * 1e3,
                PAPER_DKF[i].0,
                PAPER_DKF[i].1 * 1e3
            ));
        }
        s.push_str("\nComputation time for one 9 s run, this machine (the paper: LSTM 0.921 s, DKF-UI 6.32 s):\n\n");
        for (e, label) in result.labels.iter().enumerate() {
            if case.scores[e].is_empty() {
                continue;
            }
            let (m, sd) = stat(&case.scores[e], |r| r.seconds);
            s.push_str(&format!("- {label}: {:.3} ± {:.3} s\n", m, sd));
        }
        s.push('\n');
    }
    for (file, caption) in [
        (
            "road_psd.png",
            "Road profile of the first nominal run and its PSD against the ISO 8608 classes (paper Fig. 4)",
        ),
        (
            "estimates_force.png",
            "Normal forces, truth and estimates, first nominal run (paper Fig. 8)",
        ),
        (
            "estimates_road.png",
            "Road heights, truth and estimates, first nominal run (paper Fig. 9)",
        ),
        (
            "rmse_k.png",
            "RMSE(k) of the normal forces, first nominal run",
        ),
        (
            "relative_error.png",
            "Relative error to nominal, LF wheel (paper Figs. 16, 19)",
        ),
    ] {
        if result.sample.is_some() && (file != "relative_error.png" || result.cases.len() > 1) {
            s.push_str(&format!("![{caption}]({file})\n\n*{caption}.*\n\n"));
        }
    }
    if result.cases.len() > 1 {
        let nominal = &result.cases[0];
        s.push_str(&format!("## Relative error to nominal (paper Eq. 35, per cent; nominal = {})\n\nPositive = worse than nominal. Force uses raw MRMSE, road the band-limited MRMSE.\n\n", nominal.name));
        s.push_str("| case | estimator | force lf | force lr | force rf | force rr | road lf | road lr | road rf | road rr |\n|---|---|---|---|---|---|---|---|---|---|\n");
        for case in &result.cases[1..] {
            for (e, label) in result.labels.iter().enumerate() {
                if case.scores[e].is_empty() || nominal.scores[e].is_empty() {
                    continue;
                }
                let mut row = format!("| {} | {label} |", case.name);
                for i in 0..4 {
                    let (c, n) = (
                        stat(&case.scores[e], |r| r.force_mrmse[i]).0,
                        stat(&nominal.scores[e], |r| r.force_mrmse[i]).0,
                    );
                    row.push_str(&format!(
                        " {:+.1} |",
                        super::metrics::relative_error_percent(c, n)
                    ));
                }
                for i in 0..4 {
                    let (c, n) = (
                        stat(&case.scores[e], |r| r.road_mrmse_band[i]).0,
                        stat(&nominal.scores[e], |r| r.road_mrmse_band[i]).0,
                    );
                    row.push_str(&format!(
                        " {:+.1} |",
                        super::metrics::relative_error_percent(c, n)
                    ));
                }
                s.push_str(&row);
                s.push('\n');
            }
        }
        s.push('\n');
    }
    s
}

/// A compact terminal table of the first case.
pub fn terminal(result: &EvalResult) -> String {
    let case = &result.cases[0];
    let mut s = format!(
        "{} — force MRMSE N (band) / road band-limited MRMSE mm, mean over {} seeds\n",
        case.name,
        case.seeds.len()
    );
    s.push_str(&format!(
        "{:<28} {:>22} {:>22} {:>22} {:>22}\n",
        "estimator", "LF", "LR", "RF", "RR"
    ));
    for (e, label) in result.labels.iter().enumerate() {
        if case.scores[e].is_empty() {
            continue;
        }
        let mut row = format!("{label:<28}");
        for i in 0..4 {
            let f = stat(&case.scores[e], |r| r.force_mrmse[i]).0;
            let rb = stat(&case.scores[e], |r| r.road_mrmse_band[i]).0;
            row.push_str(&format!(
                " {:>22}",
                format!("{f:.0} N / {:.2} mm", rb * 1e3)
            ));
        }
        s.push_str(&row);
        s.push('\n');
    }
    for (label, paper) in [
        ("paper LSTM (raw)", PAPER_LSTM),
        ("paper DKF-UI (raw)", PAPER_DKF),
    ] {
        let mut row = format!("{label:<28}");
        for p in paper {
            row.push_str(&format!(
                " {:>22}",
                format!("{:.0} N / {:.2} mm", p.0, p.1 * 1e3)
            ));
        }
        s.push_str(&row);
        s.push('\n');
    }
    let (wr, _) = mean_std(
        &case
            .references
            .iter()
            .map(|r| r.warp_reference_n)
            .collect::<Vec<_>>(),
    );
    s.push_str(&format!(
        "warp reference (floor for body-only force estimates): {wr:.0} N\n"
    ));
    s
}
