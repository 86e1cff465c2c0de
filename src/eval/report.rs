//! Evaluation results and their tables: `table6.csv` (rows estimator × quantity × wheel;
//! columns mrmse, rmse, peak, mrmse_band with standard deviations over seeds), `cases.csv`
//! for studies with several cases, and a markdown report laid out like the paper's Table 6
//! with the paper's numbers beside ours, the warp reference, timings and Eq. 35.

pub use super::run::{CaseResult, EvalResult};
use super::run::{RunScores, mean_std};
use crate::wheel::{PerWheel, Wheel};

/// The paper's Table 6 (C-class road, 60 km/h): (force N, road m) per wheel lf, lr, rf, rr.
pub const PAPER_LSTM: PerWheel<(f64, f64)> = PerWheel([
    (263.08, 0.00475),
    (239.05, 0.00459),
    (236.03, 0.00491),
    (225.46, 0.00468),
]);
/// The paper's DKF-UI row.
pub const PAPER_DKF: PerWheel<(f64, f64)> = PerWheel([
    (913.19, 0.00860),
    (942.92, 0.00863),
    (867.86, 0.00549),
    (791.86, 0.00551),
]);

/// A case name as a file-name part: lower case; `+`, `−` and `→` as words (so `m_s +15 %`
/// and `m_s −15 %` stay apart), anything else but letters and digits as `_`.
pub fn slug(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| match c {
            '+' => "_plus_".to_string(),
            '−' | '-' => "_minus_".to_string(),
            '→' => "_to_".to_string(),
            c if c.is_ascii_alphanumeric() => c.to_ascii_lowercase().to_string(),
            _ => "_".to_string(),
        })
        .collect();
    s.split('_')
        .filter(|p| !p.is_empty())
        .collect::<Vec<_>>()
        .join("_")
}

/// The plots of an evaluation, as (file, caption), in report order.
pub fn plot_files(result: &EvalResult) -> Vec<(String, String)> {
    let mut files = Vec::new();
    let Some(first) = result
        .samples
        .iter()
        .find(|s| s.case == result.cases[0].name)
    else {
        return files;
    };
    let shown = result
        .plotted
        .iter()
        .map(|&e| result.labels[e].as_str())
        .collect::<Vec<_>>()
        .join("; ");
    files.push((
        "road_psd.png".into(),
        format!(
            "Road profile of the first {} run and its PSD against the ISO 8608 classes (paper Fig. 4)",
            first.case
        ),
    ));
    files.push((
        "mrmse_wheels.png".into(),
        format!(
            "{}: force and band-limited road MRMSE per wheel, mean ± standard deviation over the seeds (log axis), with the warp reference; shown: {shown}",
            result.cases[0].name
        ),
    ));
    if result.cases.len() > 1 {
        files.push((
            "mrmse_cases.png".into(),
            format!(
                "MRMSE per case, the worst wheel's mean ± standard deviation over the seeds (log axis; Eq. 35 per wheel in the table below); shown: {shown}"
            ),
        ));
    }
    for case in &result.cases {
        if !result.samples.iter().any(|s| s.case == case.name) {
            continue;
        }
        let part = slug(&case.name);
        files.push((
            format!("estimates_force_{part}.png"),
            format!(
                "Normal forces, truth and estimates, first run of {} (paper Fig. 8)",
                case.name
            ),
        ));
        files.push((
            format!("estimates_road_{part}.png"),
            format!(
                "Road heights, truth and estimates, first run of {} (paper Fig. 9)",
                case.name
            ),
        ));
    }
    files.push((
        "rmse_k.png".into(),
        format!(
            "RMSE(k) (Eq. 34) of the normal forces, first {} run (log axis)",
            first.case
        ),
    ));
    files
}

/// Write the plots of an evaluation into `dir` (the files of [`plot_files`]).
pub fn plots(result: &EvalResult, dir: &std::path::Path) -> crate::Result<Vec<String>> {
    use crate::report as plot;
    let files = plot_files(result);
    if files.is_empty() {
        return Ok(Vec::new());
    }
    let nominal = &result.cases[0];
    for s in &result.samples {
        let part = slug(&s.case);
        if s.case == nominal.name {
            plot::road_and_psd(&s.road, &dir.join("road_psd.png"))?;
            plot::rmse_k(&s.run, &s.estimates, &dir.join("rmse_k.png"))?;
        }
        let force = dir.join(format!("estimates_force_{part}.png"));
        plot::estimates_vs_truth(&s.run, &s.estimates, true, &s.case, &force)?;
        let road = dir.join(format!("estimates_road_{part}.png"));
        plot::estimates_vs_truth(&s.run, &s.estimates, false, &s.case, &road)?;
    }
    let bars = Bars::of(result);
    bars.per_wheel(&dir.join("mrmse_wheels.png"))?;
    if result.cases.len() > 1 {
        bars.per_case(&dir.join("mrmse_cases.png"))?;
    }
    Ok(files.into_iter().map(|(f, _)| f).collect())
}

/// The MRMSE bar charts' data: the estimators shown (plotted and scored at nominal), their
/// labels, and the nominal case's warp reference.
struct Bars<'a> {
    result: &'a EvalResult,
    shown: Vec<usize>,
    labels: Vec<String>,
    warp: f64,
}

impl<'a> Bars<'a> {
    fn of(result: &'a EvalResult) -> Self {
        let nominal = &result.cases[0];
        let shown: Vec<usize> = result
            .plotted
            .iter()
            .copied()
            .filter(|&e| !nominal.scores[e].is_empty())
            .collect();
        let labels = shown.iter().map(|&e| result.labels[e].clone()).collect();
        let warp = nominal.warp_reference().0;
        Bars {
            result,
            shown,
            labels,
            warp,
        }
    }

    /// Per wheel, mean ± std over the seeds, the nominal case.
    fn per_wheel(&self, path: &std::path::Path) -> crate::Result<()> {
        let nominal = &self.result.cases[0];
        let per_wheel = |f: fn(&RunScores, Wheel) -> f64, scale: f64| -> Vec<Vec<(f64, f64)>> {
            self.shown
                .iter()
                .map(|&e| {
                    Wheel::ALL
                        .iter()
                        .map(|&w| {
                            let (m, s) = stat(&nominal.scores[e], |r| f(r, w));
                            (m * scale, s * scale)
                        })
                        .collect()
                })
                .collect()
        };
        let groups: Vec<String> = Wheel::ALL.iter().map(|w| w.name().to_uppercase()).collect();
        self.draw(&groups, per_wheel, "", path)
    }

    /// Per case, the worst wheel's mean, ± its standard deviation over the seeds.
    fn per_case(&self, path: &std::path::Path) -> crate::Result<()> {
        let cases = &self.result.cases;
        let worst = |f: fn(&RunScores, Wheel) -> f64, scale: f64| -> Vec<Vec<(f64, f64)>> {
            self.shown
                .iter()
                .map(|&e| {
                    cases
                        .iter()
                        .map(|c| {
                            if c.scores[e].is_empty() {
                                return (f64::NAN, 0.0);
                            }
                            Wheel::ALL
                                .iter()
                                .map(|&w| stat(&c.scores[e], |r| f(r, w)))
                                .max_by(|a, b| a.0.total_cmp(&b.0))
                                .map(|(m, s)| (m * scale, s * scale))
                                .expect("four wheels")
                        })
                        .collect()
                })
                .collect()
        };
        let names: Vec<String> = cases.iter().map(|c| c.name.clone()).collect();
        self.draw(&names, worst, ", worst wheel", path)
    }

    /// The two panels, force (with the warp reference) and band-limited road, over `groups`;
    /// `values(score, scale)` gives each shown estimator's (mean, std) per group.
    fn draw(
        &self,
        groups: &[String],
        values: impl Fn(fn(&RunScores, Wheel) -> f64, f64) -> Vec<Vec<(f64, f64)>>,
        which: &str,
        path: &std::path::Path,
    ) -> crate::Result<()> {
        crate::report::bars_with_errors(
            groups,
            &self.labels,
            &[
                (
                    format!("normal force MRMSE{which} [N]"),
                    values(|r, w| r.force_mrmse[w], 1.0),
                    Some(("warp reference", self.warp)),
                ),
                (
                    format!("road MRMSE, band-limited{which} [mm]"),
                    values(|r, w| r.road_mrmse_band[w], 1e3),
                    None,
                ),
            ],
            path,
        )
    }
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
                for wheel in Wheel::ALL {
                    let pick =
                        |f: fn(&RunScores) -> PerWheel<f64>| stat(runs, move |r| f(r)[wheel]);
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
                    record.extend([label.clone(), q.to_string(), wheel.name().to_string()]);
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
        s.push_str(&case_markdown(result, case));
    }
    for (file, caption) in plot_files(result) {
        s.push_str(&format!("![{caption}]({file})\n\n*{caption}.*\n\n"));
    }
    if result.cases.len() > 1 {
        s.push_str(&relative_errors_markdown(result));
    }
    s
}

/// One case's section: the warp reference, every estimator's scores per wheel, the paper's
/// Table 6 beside them, and the computation times.
fn case_markdown(result: &EvalResult, case: &CaseResult) -> String {
    let mut s = String::new();
    s.push_str(&format!("## {}\n\nSeeds: {:?}.\n\n", case.name, case.seeds));
    let (wr, wrs) = case.warp_reference();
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
        for w in Wheel::ALL {
            let f = stat(runs, |r| r.force_mrmse[w]);
            let fb = stat(runs, |r| r.force_mrmse_band[w]);
            let fr = stat(runs, |r| r.force_rmse[w]);
            let r = stat(runs, |r| r.road_mrmse[w]);
            let rb = stat(runs, |r| r.road_mrmse_band[w]);
            s.push_str(&format!(
                "| {label} | {} | {:.1} ± {:.1} | {:.1} ± {:.1} | {:.1} ± {:.1} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.0} % |\n",
                w.name().to_uppercase(), f.0, f.1, fb.0, fb.1, fr.0, fr.1, r.0 * 1e3, r.1 * 1e3, rb.0 * 1e3, rb.1 * 1e3, 100.0 * warp / f.0
            ));
        }
    }
    s.push_str("\nThe paper's Table 6 (CarSim; raw MRMSE):\n\n| wheel | LSTM force | LSTM road | DKF-UI force | DKF-UI road |\n|---|---|---|---|---|\n");
    for w in Wheel::ALL {
        s.push_str(&format!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            w.name().to_uppercase(),
            PAPER_LSTM[w].0,
            PAPER_LSTM[w].1 * 1e3,
            PAPER_DKF[w].0,
            PAPER_DKF[w].1 * 1e3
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
    s
}

/// Paper Eq. 35: every case's error relative to the first (nominal) case, per wheel.
fn relative_errors_markdown(result: &EvalResult) -> String {
    let mut s = String::new();
    let nominal = &result.cases[0];
    s.push_str(&format!("## Relative error to nominal (paper Eq. 35, per cent; nominal = {})\n\nPositive = worse than nominal. Force uses raw MRMSE, road the band-limited MRMSE.\n\n", nominal.name));
    s.push_str("| case | estimator | force lf | force lr | force rf | force rr | road lf | road lr | road rf | road rr |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for case in &result.cases[1..] {
        for (e, label) in result.labels.iter().enumerate() {
            if case.scores[e].is_empty() || nominal.scores[e].is_empty() {
                continue;
            }
            let mut row = format!("| {} | {label} |", case.name);
            let quantities: [fn(&RunScores) -> PerWheel<f64>; 2] =
                [|r| r.force_mrmse, |r| r.road_mrmse_band];
            for quantity in quantities {
                for w in Wheel::ALL {
                    let (c, n) = (
                        stat(&case.scores[e], |r| quantity(r)[w]).0,
                        stat(&nominal.scores[e], |r| quantity(r)[w]).0,
                    );
                    row.push_str(&format!(
                        " {:+.1} |",
                        super::metrics::relative_error_percent(c, n)
                    ));
                }
            }
            s.push_str(&row);
            s.push('\n');
        }
    }
    s.push('\n');
    s
}

/// A study's markdown with its image links made relative to the folder above it: the
/// study's report links `x.png` beside it; the index that inlines it sits one folder up.
pub fn relink_images(markdown: &str, folder: &str) -> String {
    let mut out = String::with_capacity(markdown.len());
    let mut rest = markdown;
    while let Some(start) = rest.find("![") {
        let Some(close) = rest[start..].find("](") else {
            break;
        };
        let target = start + close + 2;
        out.push_str(&rest[..target]);
        out.push_str(folder);
        out.push('/');
        rest = &rest[target..];
    }
    out.push_str(rest);
    out
}

/// A compact terminal table of the first case, columns as wide as their widest cell.
pub fn terminal(result: &EvalResult) -> String {
    let case = &result.cases[0];
    let mut s = format!(
        "{} — force MRMSE N / road band-limited MRMSE mm, mean over {} seeds\n",
        case.name,
        case.seeds.len()
    );
    let mut rows: Vec<[String; 5]> = vec![["estimator", "LF", "LR", "RF", "RR"].map(String::from)];
    for (e, label) in result.labels.iter().enumerate() {
        if case.scores[e].is_empty() {
            continue;
        }
        let cell = |w: Wheel| {
            let f = stat(&case.scores[e], |r| r.force_mrmse[w]).0;
            let rb = stat(&case.scores[e], |r| r.road_mrmse_band[w]).0;
            format!("{f:.0} N / {:.2} mm", rb * 1e3)
        };
        let [lf, lr, rf, rr] = Wheel::ALL.map(cell);
        rows.push([label.clone(), lf, lr, rf, rr]);
    }
    for (label, paper) in [
        ("paper LSTM (raw)", PAPER_LSTM),
        ("paper DKF-UI (raw)", PAPER_DKF),
    ] {
        let cell = |w: Wheel| format!("{:.0} N / {:.2} mm", paper[w].0, paper[w].1 * 1e3);
        let [lf, lr, rf, rr] = Wheel::ALL.map(cell);
        rows.push([label.to_string(), lf, lr, rf, rr]);
    }
    let width = |c: usize| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0);
    let widths: Vec<usize> = (0..5).map(width).collect();
    for r in &rows {
        let mut line = format!("{:<w$}", r[0], w = widths[0]);
        for c in 1..5 {
            line.push_str(&format!("  {:>w$}", r[c], w = widths[c]));
        }
        s.push_str(line.trim_end());
        s.push('\n');
    }
    let (wr, _) = case.warp_reference();
    s.push_str(&format!(
        "warp reference (floor for body-only force estimates): {wr:.0} N\n"
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_names_give_distinct_file_names() {
        assert_eq!(slug("m_s +15 %"), "m_s_plus_15");
        assert_eq!(slug("m_s −15 %"), "m_s_minus_15");
        assert_eq!(slug("C→D→C (5 s of D)"), "c_to_d_to_c_5_s_of_d");
    }

    #[test]
    fn inlined_reports_link_their_images_in_their_folder() {
        let md = "# T\n\n![a caption](x.png)\n\n[a link](y.md) ![b](z.png)\n";
        assert_eq!(
            relink_images(md, "noise"),
            "# T\n\n![a caption](noise/x.png)\n\n[a link](y.md) ![b](noise/z.png)\n"
        );
    }
}

/// A study's cases side by side for the terminal (a noise sweep): one row per estimator, one
/// column per case, each cell the worst wheel's force MRMSE / band-limited road MRMSE.
pub fn terminal_cases(result: &EvalResult) -> String {
    let mut rows: Vec<Vec<String>> = vec![
        std::iter::once("estimator".to_string())
            .chain(result.cases.iter().map(|c| c.name.clone()))
            .collect(),
    ];
    for (e, label) in result.labels.iter().enumerate() {
        if result.cases.iter().any(|c| c.scores[e].is_empty()) {
            continue;
        }
        let mut row = vec![label.clone()];
        for case in &result.cases {
            let worst = |pick: &dyn Fn(&RunScores, Wheel) -> f64| {
                Wheel::ALL
                    .iter()
                    .map(|&w| stat(&case.scores[e], |r| pick(r, w)).0)
                    .fold(0.0, f64::max)
            };
            let f = worst(&|r, w| r.force_mrmse[w]);
            let rb = worst(&|r, w| r.road_mrmse_band[w]);
            row.push(format!("{f:.0} N / {:.2} mm", rb * 1e3));
        }
        rows.push(row);
    }
    let columns = rows[0].len();
    let widths: Vec<usize> = (0..columns)
        .map(|c| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0))
        .collect();
    let mut s = String::from("worst wheel per case — force MRMSE N / road band-limited MRMSE mm\n");
    for r in &rows {
        let mut line = format!("{:<w$}", r[0], w = widths[0]);
        for c in 1..columns {
            line.push_str(&format!("  {:>w$}", r[c], w = widths[c]));
        }
        s.push_str(line.trim_end());
        s.push('\n');
    }
    s
}
