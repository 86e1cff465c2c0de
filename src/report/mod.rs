//! PNG plots of an evaluation (plotters, bitmap backend, the DejaVu Sans font compiled in):
//! the road and its PSD against the ISO 8608 class lines (paper Fig. 4), estimates against
//! truth per wheel (Figs. 8–9, the headline estimators only), RMSE(k) curves, and bars of
//! MRMSE per wheel or per case with error bars over seeds on log axes.

use crate::error::{Error, Result};
use crate::estimators::Estimates;
use crate::eval::metrics;
use crate::io::Table;
use crate::road::{IsoSpectrum, RoadClass, RoadProfile, welch_psd};
use crate::wheel::{Wheel, wheel_column};
use plotters::prelude::*;
use std::path::Path;

static FONT: std::sync::Once = std::sync::Once::new();

fn font() {
    FONT.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("DejaVuSans.ttf"),
        );
    });
}

fn err<E: std::fmt::Debug>(path: &Path) -> impl Fn(E) -> Error + '_ {
    move |e| Error::Invalid(format!("{}: plotting failed: {e:?}", path.display()))
}

const COLORS: [RGBColor; 8] = [
    RGBColor(0, 0, 0),
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];

/// Draw into a temporary PNG next to `path`, then rename (atomic).
fn with_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    font();
    crate::io::write_atomic_with(path, |tmp| {
        let root = BitMapBackend::new(tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(err(path))?;
        draw(&root)?;
        root.present().map_err(err(path))
    })
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let pad = 0.05 * (hi - lo).max(1e-12);
    (lo - pad, hi + pad)
}

/// Road profile and its Welch PSD against the ISO 8608 class lines (Fig. 4).
pub fn road_and_psd(road: &RoadProfile, path: &Path) -> Result<()> {
    with_png(path, (1200, 900), |root| {
        let (top, bottom) = root.split_vertically(350);
        let x: Vec<f64> = (0..road.len())
            .map(|i| road.x0_m + i as f64 * road.dx_m)
            .collect();
        let (zlo, zhi) = range(road.left_m.iter().chain(&road.right_m).map(|z| z * 1e3));
        let mut c = ChartBuilder::on(&top)
            .caption("Road profile (left and right tracks)", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x[0]..x[x.len() - 1], zlo..zhi)
            .map_err(err(path))?;
        c.configure_mesh()
            .x_desc("distance [m]")
            .y_desc("height [mm]")
            .draw()
            .map_err(err(path))?;
        for (i, (z, name)) in [(&road.left_m, "left"), (&road.right_m, "right")]
            .into_iter()
            .enumerate()
        {
            c.draw_series(LineSeries::new(
                x.iter().zip(z.iter()).map(|(a, b)| (*a, b * 1e3)),
                COLORS[i + 1],
            ))
            .map_err(err(path))?
            .label(name)
            .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], COLORS[i + 1]));
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err(path))?;
        let segment = 4096.min(road.len());
        let (f, pl) = welch_psd(&road.left_m, road.dx_m, segment);
        let (_, pr) = welch_psd(&road.right_m, road.dx_m, segment);
        let mut c = ChartBuilder::on(&bottom)
            .caption(
                "Displacement PSD vs ISO 8608 (geometric-mean class values, w = 2)",
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d((0.01f64..3.0).log_scale(), (1e-9f64..1e-1).log_scale())
            .map_err(err(path))?;
        c.configure_mesh()
            .x_desc("spatial frequency [cycle/m]")
            .y_desc("Gd [m³]")
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(err(path))?;
        for (i, (p, name)) in [(&pl, "left"), (&pr, "right")].into_iter().enumerate() {
            c.draw_series(LineSeries::new(
                f.iter()
                    .zip(p.iter())
                    .filter(|(a, b)| **a >= 0.01 && **a <= 3.0 && **b > 0.0)
                    .map(|(a, b)| (*a, *b)),
                COLORS[i + 1],
            ))
            .map_err(err(path))?
            .label(format!("Welch PSD, {name}"))
            .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], COLORS[i + 1]));
        }
        for class in [RoadClass::B, RoadClass::C, RoadClass::D, RoadClass::E] {
            let s = IsoSpectrum {
                gd_n0_m3: class.gd_n0_m3(),
                waviness: 2.0,
            };
            c.draw_series(LineSeries::new(
                (0..60)
                    .map(|k| 0.01 * 300f64.powf(k as f64 / 59.0))
                    .map(|n| (n, s.gd_m3(n))),
                BLACK.mix(0.5),
            ))
            .map_err(err(path))?;
            c.draw_series(std::iter::once(Text::new(
                format!("{class:?}"),
                (2.2, s.gd_m3(2.2) * 1.6),
                ("sans-serif", 16),
            )))
            .map_err(err(path))?;
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err(path))?;
        Ok(())
    })
}

/// A legend strip across the top of a figure: one entry per (label, colour).
fn legend_strip(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    entries: &[(String, RGBColor)],
    path: &Path,
) -> Result<()> {
    let (w, _) = area.dim_in_pixel();
    let per_row = 2usize;
    let col = w as i32 / per_row as i32;
    for (k, (label, color)) in entries.iter().enumerate() {
        let x = 20 + (k % per_row) as i32 * col;
        let y = 14 + (k / per_row) as i32 * 26;
        area.draw(&PathElement::new(
            vec![(x, y + 8), (x + 30, y + 8)],
            color.stroke_width(3),
        ))
        .map_err(err(path))?;
        area.draw(&Text::new(label.clone(), (x + 38, y), ("sans-serif", 17)))
            .map_err(err(path))?;
    }
    Ok(())
}

/// The values 1, 2 and 5 × 10^k within (lo, hi).
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut decade = 10f64.powf(lo.log10().floor());
    while decade < hi {
        for m in [1.0, 2.0, 5.0] {
            let v = m * decade;
            if v > lo && v < hi {
                out.push(v);
            }
        }
        decade *= 10.0;
    }
    out
}

/// A log axis's label: three significant digits at most, no trailing zeros.
fn significant(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// The colour of the k-th estimator (truth is black).
fn estimator_color(k: usize) -> RGBColor {
    COLORS[1 + k % 7]
}

/// Truth against the shown estimators per wheel (Figs. 8–9), 1–2.5 s of one run of `case`:
/// `force` true for normal forces. The legend sits in a strip above the panels.
pub fn estimates_vs_truth(
    run: &Table,
    estimates: &[(String, Estimates)],
    force: bool,
    case: &str,
    path: &Path,
) -> Result<()> {
    let t = run.column("t_s", "run")?.to_vec();
    let (prefix, unit, scale, title) = if force {
        ("fz", "n", 1.0, "normal force [N]")
    } else {
        ("road", "m", 1e3, "road height [mm]")
    };
    let strip = 40 + 26 * (estimates.len() + 1).div_ceil(2) as u32;
    with_png(path, (1400, 900 + strip), |root| {
        let (top, body) = root.split_vertically(strip);
        top.draw(&Text::new(
            format!("{case}: {title}"),
            (20, 4),
            ("sans-serif", 20),
        ))
        .map_err(err(path))?;
        let mut entries = vec![("truth (plant)".to_string(), COLORS[0])];
        entries.extend(
            estimates
                .iter()
                .enumerate()
                .map(|(k, (l, _))| (l.clone(), estimator_color(k))),
        );
        legend_strip(&top.margin(26, 0, 0, 0), &entries, path)?;
        let areas = body.split_evenly((2, 2));
        for (area, w) in areas.iter().zip(Wheel::ALL) {
            let truth = run.column(&wheel_column(prefix, w, unit), "run")?;
            // 1.5 s after the settling time (longer is a smear at 1 kHz), scaled to the
            // truth (±25 % of its span).
            let (t0, t1) = (t[0] + 1.0, (t[0] + 2.5).min(t[t.len() - 1]));
            let shown = |k: usize| t[k] >= t0 && t[k] <= t1;
            let (lo, hi) = range((0..t.len()).filter(|k| shown(*k)).map(|k| truth[k] * scale));
            let pad = 0.25 * (hi - lo);
            let (lo, hi) = (lo - pad, hi + pad);
            let mut c = ChartBuilder::on(area)
                .caption(w.name().to_uppercase(), ("sans-serif", 20))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(65)
                .build_cartesian_2d(t0..t1, lo..hi)
                .map_err(err(path))?;
            c.configure_mesh()
                .x_desc("t [s]")
                .y_desc(title)
                .draw()
                .map_err(err(path))?;
            let clip = |v: f64| v.clamp(lo, hi);
            for (k, (_, e)) in estimates.iter().enumerate() {
                let s = if force { &e.fz_n[w] } else { &e.road_m[w] };
                c.draw_series(LineSeries::new(
                    (0..t.len())
                        .filter(|k| shown(*k))
                        .map(|k| (t[k], clip(s[k] * scale))),
                    estimator_color(k),
                ))
                .map_err(err(path))?;
            }
            // The truth on top: where an estimate leaves it, the estimate shows.
            c.draw_series(LineSeries::new(
                (0..t.len())
                    .filter(|k| shown(*k))
                    .map(|k| (t[k], truth[k] * scale)),
                COLORS[0].stroke_width(2),
            ))
            .map_err(err(path))?;
        }
        Ok(())
    })
}

/// RMSE(k) (Eq. 34) of the normal force per wheel and shown estimator, on a log axis.
pub fn rmse_k(run: &Table, estimates: &[(String, Estimates)], path: &Path) -> Result<()> {
    let t = run.column("t_s", "run")?.to_vec();
    let strip = 14 + 26 * estimates.len().div_ceil(2) as u32;
    with_png(path, (1400, 900 + strip), |root| {
        let (top, body) = root.split_vertically(strip);
        let entries: Vec<(String, RGBColor)> = estimates
            .iter()
            .enumerate()
            .map(|(k, (l, _))| (l.clone(), estimator_color(k)))
            .collect();
        legend_strip(&top, &entries, path)?;
        let areas = body.split_evenly((2, 2));
        for (area, w) in areas.iter().zip(Wheel::ALL) {
            let truth = run.column(&wheel_column("fz", w, "n"), "run")?;
            let curves: Vec<Vec<f64>> = estimates
                .iter()
                .map(|(_, e)| metrics::rmse_k(truth, &e.fz_n[w]))
                .collect();
            // From the tenth of the run on: the first samples' RMSE(k) is of a few samples.
            let tail = || {
                curves
                    .iter()
                    .flat_map(|c| c[c.len() / 10..].iter())
                    .cloned()
            };
            let hi = tail().fold(1.0, f64::max) * 1.5;
            let lo = tail().filter(|v| *v > 0.0).fold(hi, f64::min) / 1.5;
            let mut c = ChartBuilder::on(area)
                .caption(
                    format!("{} — RMSE(k) of the normal force", w.name().to_uppercase()),
                    ("sans-serif", 20),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(65)
                .build_cartesian_2d(t[0]..t[t.len() - 1], (lo..hi).log_scale())
                .map_err(err(path))?;
            c.configure_mesh()
                .x_desc("t [s]")
                .y_desc("RMSE(k) [N]")
                .y_labels(15)
                .y_label_formatter(&|v| significant(*v))
                .draw()
                .map_err(err(path))?;
            for (k, curve) in curves.iter().enumerate() {
                c.draw_series(LineSeries::new(
                    t.iter()
                        .zip(curve)
                        .skip(curve.len() / 10)
                        .map(|(a, b)| (*a, b.clamp(lo, hi))),
                    estimator_color(k).stroke_width(2),
                ))
                .map_err(err(path))?;
            }
        }
        Ok(())
    })
}

/// One panel of [`bars_with_errors`]: its y label, `values[estimator][group] = (mean, std)`
/// and an optional reference line (label, value).
pub type BarPanel = (String, Vec<Vec<(f64, f64)>>, Option<(&'static str, f64)>);

/// A bar panel's log-axis range: the bars' mean ± std (the lower end no lower than a third
/// of the mean) and the reference line, with a margin.
fn panel_range(values: &[Vec<(f64, f64)>], reference: Option<(&str, f64)>) -> (f64, f64) {
    let finite = || {
        values
            .iter()
            .flatten()
            .filter(|(m, _)| m.is_finite() && *m > 0.0)
    };
    let mut hi = finite()
        .map(|(m, s)| m + s)
        .fold(f64::MIN_POSITIVE, f64::max);
    let mut lo = finite()
        .map(|(m, s)| (m - s).max(m / 3.0))
        .fold(hi, f64::min);
    if let Some((_, r)) = reference {
        hi = hi.max(r);
        lo = lo.min(r);
    }
    (lo / 1.6, hi * 1.6)
}

/// A bar from `x0` to `x1` up to `mean` and its ± `sd` whisker, clipped to `lo..hi`.
fn bar_with_whisker(
    x0: f64,
    x1: f64,
    mean: f64,
    sd: f64,
    (lo, hi): (f64, f64),
    color: RGBColor,
) -> (Rectangle<(f64, f64)>, [PathElement<(f64, f64)>; 3]) {
    let xm = 0.5 * (x0 + x1);
    let (a, b) = ((mean - sd).max(lo), (mean + sd).min(hi));
    let whisker = 0.25 * (x1 - x0);
    let bar = Rectangle::new([(x0, lo), (x1, mean)], color.mix(0.75).filled());
    let segments = [
        vec![(xm, a), (xm, b)],
        vec![(xm - whisker, a), (xm + whisker, a)],
        vec![(xm - whisker, b), (xm + whisker, b)],
    ]
    .map(|seg| PathElement::new(seg, BLACK));
    (bar, segments)
}

/// Grouped bars with error bars (mean ± standard deviation over seeds) on a log axis, one
/// panel per quantity; `groups` along x, one bar per estimator in each group.
pub fn bars_with_errors(
    groups: &[String],
    labels: &[String],
    panels: &[BarPanel],
    path: &Path,
) -> Result<()> {
    let strip = 14 + 26 * labels.len().div_ceil(2) as u32;
    with_png(path, (1400, strip + 480 * panels.len() as u32), |root| {
        let (top, body) = root.split_vertically(strip);
        let entries: Vec<(String, RGBColor)> = labels
            .iter()
            .enumerate()
            .map(|(k, l)| (l.clone(), estimator_color(k)))
            .collect();
        legend_strip(&top, &entries, path)?;
        let areas = body.split_evenly((panels.len(), 1));
        for (area, (title, values, reference)) in areas.iter().zip(panels) {
            let (lo, hi) = panel_range(values, *reference);
            let n = groups.len() as f64;
            let mut c = ChartBuilder::on(area)
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(-0.5..n - 0.5, (lo..hi).log_scale())
                .map_err(err(path))?;
            c.configure_mesh()
                .disable_x_mesh()
                .x_labels(groups.len())
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 0.01 && i >= 0.0 {
                        groups.get(i as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .y_desc(title.as_str())
                .y_labels(0)
                .draw()
                .map_err(err(path))?;
            // plotters labels a log axis at its decades only: 1, 2 and 5 × 10^k here.
            for v in log_ticks(lo, hi) {
                let line = PathElement::new(vec![(-0.5, v), (n - 0.5, v)], BLACK.mix(0.15));
                c.draw_series(std::iter::once(line)).map_err(err(path))?;
                let label = Text::new(significant(v), (-0.49, v), ("sans-serif", 13));
                c.draw_series(std::iter::once(label)).map_err(err(path))?;
            }
            let m = labels.len().max(1) as f64;
            for (ei, row) in values.iter().enumerate() {
                let color = estimator_color(ei);
                for (gi, (mean, sd)) in row.iter().enumerate() {
                    if !(mean.is_finite() && *mean > 0.0) {
                        continue;
                    }
                    let x0 = gi as f64 - 0.4 + 0.8 * ei as f64 / m;
                    let (bar, whisker) =
                        bar_with_whisker(x0, x0 + 0.8 / m, *mean, *sd, (lo, hi), color);
                    c.draw_series(std::iter::once(bar)).map_err(err(path))?;
                    c.draw_series(whisker).map_err(err(path))?;
                }
            }
            if let Some((name, r)) = reference {
                c.draw_series(std::iter::once(PathElement::new(
                    vec![(-0.5, *r), (n - 0.5, *r)],
                    BLACK.mix(0.6).stroke_width(2),
                )))
                .map_err(err(path))?;
                c.draw_series(std::iter::once(Text::new(
                    format!("{name} {r:.0}"),
                    (-0.45, *r * 1.08),
                    ("sans-serif", 15),
                )))
                .map_err(err(path))?;
            }
        }
        Ok(())
    })
}

/// Search summary: validation loss of each finished trial against one hyper-parameter
/// (log axis for the loss), pruned trials in grey.
pub fn search_scatter(
    parameter: &str,
    points: &[(f64, f64, bool)],
    log_x: bool,
    path: &Path,
) -> Result<()> {
    with_png(path, (640, 420), |root| {
        let tx = |v: f64| if log_x { v.max(1e-300).log10() } else { v };
        let (x0, x1) = range(points.iter().map(|p| tx(p.0)));
        let (y0, y1) = range(points.iter().map(|p| p.1.max(1e-12).log10()));
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("validation loss vs {parameter}"),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err(path))?;
        chart
            .configure_mesh()
            .x_desc(if log_x {
                format!("log10 {parameter}")
            } else {
                parameter.to_string()
            })
            .y_desc("log10 validation loss")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err(path))?;
        chart
            .draw_series(points.iter().map(|&(x, y, pruned)| {
                let color = if pruned {
                    RGBColor(160, 160, 160)
                } else {
                    COLORS[2]
                };
                Circle::new((tx(x), y.max(1e-12).log10()), 4, color.filled())
            }))
            .map_err(err(path))?;
        Ok(())
    })
}
