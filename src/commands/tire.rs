//! `roadsense tire`: one MF 5.2 evaluation as JSON on stdout, optionally a slip sweep CSV.

use crate::cli::TireArgs;
use anyhow::{Context, bail};
use roadsense::io::{Table, write_atomic};
use roadsense::vehicle::tire::Mf52Tire;
use std::process::ExitCode;

pub fn run(args: TireArgs) -> anyhow::Result<ExitCode> {
    for (name, v) in [
        ("--fz-n", args.fz_n),
        ("--kappa", args.kappa),
        ("--alpha-rad", args.alpha_rad),
        ("--gamma-rad", args.gamma_rad),
    ] {
        if !v.is_finite() {
            bail!("{name}: must be a finite number, got {v}");
        }
    }
    if args.fz_n < 0.0 {
        bail!(
            "--fz-n: a vertical load cannot be negative, got {} N",
            args.fz_n
        );
    }
    let tire = Mf52Tire::from_file(&args.tir)?;
    let f = tire.forces(args.fz_n, args.kappa, args.alpha_rad, args.gamma_rad);
    println!(
        "{}",
        serde_json::json!({ "fx_n": f.fx_n, "fy_n": f.fy_n, "mz_nm": f.mz_nm })
    );
    if let Some(path) = &args.sweep {
        let mut cols: [Vec<f64>; 7] = Default::default();
        let mut push = |kappa: f64, alpha: f64| {
            let f = tire.forces(args.fz_n, kappa, alpha, args.gamma_rad);
            for (c, v) in cols.iter_mut().zip([
                args.fz_n,
                kappa,
                alpha,
                args.gamma_rad,
                f.fx_n,
                f.fy_n,
                f.mz_nm,
            ]) {
                c.push(v);
            }
        };
        for i in -100..=100 {
            push(i as f64 * 0.005, args.alpha_rad);
        }
        for i in -100..=100 {
            push(args.kappa, i as f64 * 0.005);
        }
        let mut table = Table::new();
        for (name, col) in [
            "fz_n",
            "kappa",
            "alpha_rad",
            "gamma_rad",
            "fx_n",
            "fy_n",
            "mz_nm",
        ]
        .into_iter()
        .zip(cols)
        {
            table.push(name, col);
        }
        write_atomic(path, &table.to_csv_bytes())
            .with_context(|| format!("writing sweep {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}
