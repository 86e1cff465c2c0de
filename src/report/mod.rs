//! PNG plots of an evaluation (plotters, bitmap backend, the DejaVu Sans font compiled in):
//! the road and its PSD against the ISO 8608 class lines (paper Fig. 4), estimates against
//! truth per wheel (Figs. 8–9), RMSE(k) curves, and relative-error bars (Figs. 16, 19).

use crate::error::{Error, Result};
use crate::estimators::Estimates;
use crate::eval::metrics;
use crate::io::Table;
use crate::road::{IsoSpectrum, RoadClass, RoadProfile, welch_psd};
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
    let tmp = path.with_extension(format!("tmp-{}.png", std::process::id()));
    {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(err(path))?;
        draw(&root)?;
        root.present().map_err(err(path))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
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

/// Truth against each estimator per wheel (Figs. 8–9): `force` true for normal forces.
pub fn estimates_vs_truth(
    run: &Table,
    estimates: &[(String, Estimates)],
    force: bool,
    path: &Path,
) -> Result<()> {
    let t = run.column("t_s", "run")?.to_vec();
    let (prefix, unit, scale, title) = if force {
        ("fz", "n", 1.0, "normal force [N]")
    } else {
        ("road", "m", 1e3, "road height [mm]")
    };
    with_png(path, (1400, 900), |root| {
        let areas = root.split_evenly((2, 2));
        for (i, (area, w)) in areas.iter().zip(["lf", "lr", "rf", "rr"]).enumerate() {
            let truth = run.column(&format!("{prefix}_{w}_{unit}"), "run")?;
            let series: Vec<&Vec<f64>> = estimates
                .iter()
                .map(|(_, e)| if force { &e.fz_n[i] } else { &e.road_m[i] })
                .collect();
            // A 3 s window after the settling time, scaled to the truth (±25 % of its span).
            let (t0, t1) = (t[0] + 1.0, (t[0] + 4.0).min(t[t.len() - 1]));
            let shown = |k: usize| t[k] >= t0 && t[k] <= t1;
            let (lo, hi) = range((0..t.len()).filter(|k| shown(*k)).map(|k| truth[k] * scale));
            let pad = 0.25 * (hi - lo);
            let (lo, hi) = (lo - pad, hi + pad);
            let mut c = ChartBuilder::on(area)
                .caption(w.to_uppercase(), ("sans-serif", 20))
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
            c.draw_series(LineSeries::new(
                (0..t.len())
                    .filter(|k| shown(*k))
                    .map(|k| (t[k], truth[k] * scale)),
                COLORS[0].stroke_width(2),
            ))
            .map_err(err(path))?
            .label("truth (plant)")
            .legend(|(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], COLORS[0]));
            for (k, ((label, _), s)) in estimates.iter().zip(&series).enumerate() {
                let color = COLORS[1 + k % 7];
                c.draw_series(LineSeries::new(
                    (0..t.len())
                        .filter(|k| shown(*k))
                        .map(|k| (t[k], clip(s[k] * scale))),
                    color,
                ))
                .map_err(err(path))?
                .label(label.clone())
                .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], color));
            }
            if i == 0 {
                c.configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()
                    .map_err(err(path))?;
            }
        }
        Ok(())
    })
}

/// RMSE(k) (Eq. 34) of the normal force per wheel and estimator.
pub fn rmse_k(run: &Table, estimates: &[(String, Estimates)], path: &Path) -> Result<()> {
    let t = run.column("t_s", "run")?.to_vec();
    with_png(path, (1400, 900), |root| {
        let areas = root.split_evenly((2, 2));
        for (i, (area, w)) in areas.iter().zip(["lf", "lr", "rf", "rr"]).enumerate() {
            let truth = run.column(&format!("fz_{w}_n"), "run")?;
            let curves: Vec<Vec<f64>> = estimates
                .iter()
                .map(|(_, e)| metrics::rmse_k(truth, &e.fz_n[i]))
                .collect();
            let hi = curves
                .iter()
                .flat_map(|c| c[c.len() / 10..].iter())
                .cloned()
                .fold(1.0, f64::max)
                * 1.1;
            let mut c = ChartBuilder::on(area)
                .caption(
                    format!("{} — RMSE(k) of the normal force", w.to_uppercase()),
                    ("sans-serif", 20),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(65)
                .build_cartesian_2d(t[0]..t[t.len() - 1], 0.0..hi)
                .map_err(err(path))?;
            c.configure_mesh()
                .x_desc("t [s]")
                .y_desc("RMSE(k) [N]")
                .draw()
                .map_err(err(path))?;
            for (k, ((label, _), curve)) in estimates.iter().zip(&curves).enumerate() {
                let color = COLORS[1 + k % 7];
                c.draw_series(LineSeries::new(
                    t.iter().zip(curve).map(|(a, b)| (*a, b.min(hi))),
                    color,
                ))
                .map_err(err(path))?
                .label(label.clone())
                .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], color));
            }
            if i == 0 {
                c.configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()
                    .map_err(err(path))?;
            }
        }
        Ok(())
    })
}

/// Grouped bars: `values[case][estimator]` (per cent), one panel per quantity.
pub fn relative_error_bars(
    cases: &[String],
    labels: &[String],
    panels: &[(&str, Vec<Vec<f64>>)],
    path: &Path,
) -> Result<()> {
    with_png(path, (1400, 500 * panels.len() as u32), |root| {
        let areas = root.split_evenly((panels.len(), 1));
        for (area, (title, values)) in areas.iter().zip(panels) {
            let (lo, hi) = range(values.iter().flatten().cloned().chain([0.0]));
            let n = cases.len() as f64;
            let mut c = ChartBuilder::on(area)
                .caption(*title, ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
                .map_err(err(path))?;
            c.configure_mesh()
                .disable_x_mesh()
                .x_labels(cases.len())
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 0.01 && i >= 0.0 {
                        cases.get(i as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .y_desc("relative error to nominal [%]")
                .draw()
                .map_err(err(path))?;
            let m = labels.len() as f64;
            for (ci, row) in values.iter().enumerate() {
                for (ei, v) in row.iter().enumerate() {
                    let color = COLORS[1 + ei % 7];
                    let x0 = ci as f64 - 0.4 + 0.8 * ei as f64 / m;
                    let bar = Rectangle::new([(x0, 0.0), (x0 + 0.8 / m, *v)], color.filled());
                    let s = c.draw_series(std::iter::once(bar)).map_err(err(path))?;
                    if ci == 0 {
                        s.label(labels[ei].clone()).legend(move |(a, b)| {
                            Rectangle::new([(a, b - 5), (a + 15, b + 5)], color.filled())
                        });
                    }
                }
            }
            c.configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(err(path))?;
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
