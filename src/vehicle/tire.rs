//! Pacejka Magic Formula 5.2 tyre (MF-Tyre 5.2 / PAC2002 family) and its `.tir` reader.
//!
//! Equations after Pacejka, "Tire and Vehicle Dynamics" (MF-Tyre 5.2 as implemented by
//! MFeval's `MagicFormula52`): pure longitudinal and lateral slip with load dependence
//! (`Fz0' = LFZO·FNOMIN`), camber, scaling factors; combined slip through the weighting
//! functions `Gxa` and `Gyk`; aligning moment `Mz` with pneumatic trail and residual torque;
//! vertical force from VERTICAL_STIFFNESS and VERTICAL_DAMPING with lift-off; effective
//! rolling radius from BREFF, DREFF, FREFF. Signs are ISO-W (CONVENTIONS.md): `κ > 0`
//! driving gives `Fx > 0`; `α > 0` gives `Fy < 0` for an ordinary tyre.

use crate::error::{Error, Result};
use std::collections::HashMap;
use std::f64::consts::FRAC_2_PI;
use std::path::Path;

/// One value of a `.tir` file.
#[derive(Debug, Clone, PartialEq)]
pub enum TirValue {
    Number(f64),
    Text(String),
}

/// A parsed `.tir` property file: sections of `KEY = value`, plus the `[SHAPE]` table.
#[derive(Debug, Clone, Default)]
pub struct TirFile {
    /// Section name (upper case) → key (upper case) → (value, line number).
    pub sections: HashMap<String, HashMap<String, (TirValue, usize)>>,
    /// Rows of the `[SHAPE]` table (radial, width).
    pub shape: Vec<(f64, f64)>,
    /// Where the file came from, for messages.
    pub source: String,
}

/// Strip a `$` or `!` comment that is not inside a quoted string.
fn strip_comment(line: &str) -> &str {
    let mut quoted = false;
    for (i, c) in line.char_indices() {
        match c {
            '\'' => quoted = !quoted,
            '$' | '!' if !quoted => return &line[..i],
            _ => {}
        }
    }
    line
}

impl TirFile {
    /// Read and parse a `.tir` file.
    pub fn read(path: &Path) -> Result<TirFile> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        TirFile::parse(&text, path)
    }

    /// Parse `.tir` text; `path` names the source in messages.
    pub fn parse(text: &str, path: &Path) -> Result<TirFile> {
        let mut file = TirFile {
            source: path.display().to_string(),
            ..TirFile::default()
        };
        let mut section: Option<String> = None;
        for (index, raw) in text.lines().enumerate() {
            let line_no = index + 1;
            let line = strip_comment(raw).trim();
            if line.is_empty() {
                continue;
            }
            if line.starts_with('[') {
                let Some(end) = line.find(']') else {
                    return Err(Error::line(
                        path,
                        line_no,
                        format!("unclosed section header `{line}`"),
                    ));
                };
                let name = line[1..end].trim().to_ascii_uppercase();
                if name.is_empty() {
                    return Err(Error::line(path, line_no, "empty section name"));
                }
                file.sections.entry(name.clone()).or_default();
                section = Some(name);
                continue;
            }
            let Some(current) = section.clone() else {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("`{line}` comes before any [SECTION]"),
                ));
            };
            if current == "SHAPE" {
                if line.starts_with('{') {
                    continue; // column header such as {radial width}
                }
                let numbers: Vec<f64> = line
                    .split_whitespace()
                    .filter_map(|t| t.parse().ok())
                    .collect();
                if numbers.len() != 2 || line.split_whitespace().count() != 2 {
                    return Err(Error::line(
                        path,
                        line_no,
                        format!("a [SHAPE] row needs two numbers, found `{line}`"),
                    ));
                }
                file.shape.push((numbers[0], numbers[1]));
                continue;
            }
            let Some((key, value)) = line.split_once('=') else {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("expected `KEY = value`, found `{line}`"),
                ));
            };
            let key = key.trim().to_ascii_uppercase();
            if key.is_empty() || !key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("`{}` is not a key name", key),
                ));
            }
            let value = value.trim();
            let parsed = if let Some(inner) = value.strip_prefix('\'') {
                let Some(text) = inner.strip_suffix('\'') else {
                    return Err(Error::line(
                        path,
                        line_no,
                        format!("{key}: unterminated string {value}"),
                    ));
                };
                TirValue::Text(text.to_string())
            } else {
                match value.parse::<f64>() {
                    Ok(v) if v.is_finite() => TirValue::Number(v),
                    _ => {
                        return Err(Error::line(
                            path,
                            line_no,
                            format!("{key}: `{value}` is not a number"),
                        ));
                    }
                }
            };
            file.sections
                .entry(current)
                .or_default()
                .insert(key, (parsed, line_no));
        }
        Ok(file)
    }

    fn require_section(&self, name: &str) -> Result<&HashMap<String, (TirValue, usize)>> {
        self.sections
            .get(name)
            .ok_or_else(|| Error::Invalid(format!("{}: missing section [{name}]", self.source)))
    }

    /// A number anywhere in the file (coefficient names are unique across sections).
    pub fn number(&self, key: &str) -> Result<Option<f64>> {
        for values in self.sections.values() {
            if let Some((value, line)) = values.get(key) {
                return match value {
                    TirValue::Number(v) => Ok(Some(*v)),
                    TirValue::Text(t) => Err(Error::line(
                        Path::new(&self.source),
                        *line,
                        format!("{key}: expected a number, found '{t}'"),
                    )),
                };
            }
        }
        Ok(None)
    }

    fn required_number(&self, section: &str, key: &str) -> Result<f64> {
        let values = self.require_section(section)?;
        match values.get(key) {
            Some((TirValue::Number(v), _)) => Ok(*v),
            Some((TirValue::Text(t), line)) => Err(Error::line(
                Path::new(&self.source),
                *line,
                format!("{key}: expected a number, found '{t}'"),
            )),
            None => Err(Error::Invalid(format!(
                "{}: [{section}] lacks {key}",
                self.source
            ))),
        }
    }

    /// Check the `[UNITS]` section: SI only.
    fn check_units(&self) -> Result<()> {
        let units = self.require_section("UNITS")?;
        let allowed: [(&str, &[&str]); 5] = [
            ("LENGTH", &["meter", "metre", "m"]),
            ("FORCE", &["newton", "n"]),
            ("ANGLE", &["radian", "radians", "rad"]),
            ("MASS", &["kg", "kilogram"]),
            ("TIME", &["second", "sec", "s"]),
        ];
        for (key, ok) in allowed {
            match units.get(key) {
                Some((TirValue::Text(t), line)) => {
                    if !ok.contains(&t.trim().to_ascii_lowercase().as_str()) {
                        return Err(Error::line(
                            Path::new(&self.source),
                            *line,
                            format!("{key} = '{t}': only SI units are supported ({})", ok[0]),
                        ));
                    }
                }
                Some((TirValue::Number(_), line)) => {
                    return Err(Error::line(
                        Path::new(&self.source),
                        *line,
                        format!("{key}: expected a quoted unit name"),
                    ));
                }
                None => {
                    return Err(Error::Invalid(format!(
                        "{}: [UNITS] lacks {key}",
                        self.source
                    )));
                }
            }
        }
        Ok(())
    }
}

macro_rules! mf52_coefficients {
    (scaling: [$($s:ident),* $(,)?], other: [$($c:ident),* $(,)?]) => {
        /// MF 5.2 coefficients, named as in the `.tir` file. A coefficient missing from the
        /// file takes the MF 5.2 default: scaling factors (L…) 1, everything else 0.
        #[allow(non_snake_case)]
        #[derive(Debug, Clone, PartialEq)]
        pub struct Mf52Coefficients {
            $(pub $s: f64,)*
            $(pub $c: f64,)*
        }

        impl Mf52Coefficients {
            fn from_tir(tir: &TirFile) -> Result<Self> {
                Ok(Mf52Coefficients {
                    $($s: tir.number(stringify!($s))?.unwrap_or(1.0),)*
                    $($c: tir.number(stringify!($c))?.unwrap_or(0.0),)*
                })
            }
        }
    };
}

mf52_coefficients!(
    scaling: [LFZO, LCX, LMUX, LEX, LKX, LHX, LVX, LGAX, LCY, LMUY, LEY, LKY, LHY, LVY, LGAY,
              LTR, LRES, LGAZ, LXAL, LYKA, LVYKA, LS],
    other: [PCX1, PDX1, PDX2, PDX3, PEX1, PEX2, PEX3, PEX4, PKX1, PKX2, PKX3, PHX1, PHX2, PVX1, PVX2,
            RBX1, RBX2, RCX1, REX1, REX2, RHX1,
            PCY1, PDY1, PDY2, PDY3, PEY1, PEY2, PEY3, PEY4, PKY1, PKY2, PKY3, PHY1, PHY2, PHY3,
            PVY1, PVY2, PVY3, PVY4, RBY1, RBY2, RBY3, RCY1, REY1, REY2, RHY1, RHY2,
            RVY1, RVY2, RVY3, RVY4, RVY5, RVY6,
            QBZ1, QBZ2, QBZ3, QBZ4, QBZ5, QBZ9, QBZ10, QCZ1, QDZ1, QDZ2, QDZ3, QDZ4, QDZ6, QDZ7,
            QDZ8, QDZ9, QEZ1, QEZ2, QEZ3, QEZ4, QEZ5, QHZ1, QHZ2, QHZ3, QHZ4, SSZ1, SSZ2, SSZ3, SSZ4,
            BREFF, DREFF, FREFF]
);

/// A Magic Formula 5.2 tyre.
#[derive(Debug, Clone, PartialEq)]
pub struct Mf52Tire {
    /// Coefficients from the file.
    pub c: Mf52Coefficients,
    /// Nominal load FNOMIN, N.
    pub fnomin_n: f64,
    /// Unloaded radius R0, m.
    pub unloaded_radius_m: f64,
    /// Vertical stiffness, N/m.
    pub vertical_stiffness_npm: f64,
    /// Vertical damping, N·s/m.
    pub vertical_damping_nspm: f64,
    /// Where the coefficients came from.
    pub source: String,
}

/// Forces and moment at the contact patch (ISO-W), N and N·m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TireForces {
    pub fx_n: f64,
    pub fy_n: f64,
    pub mz_nm: f64,
}

/// Pure-slip results with the intermediate quantities Mz and the combined slip need.
#[derive(Debug, Clone, Copy)]
struct PureSlip {
    fx0: f64,
    fy0: f64,
    kx: f64,
    ky: f64,
    mu_y: f64,
    by: f64,
    cy: f64,
    shy: f64,
    svy: f64,
}

/// The Magic Formula itself: `D sin(C atan(B x − E (B x − atan(B x))))`.
fn magic(b: f64, c: f64, d: f64, e: f64, x: f64) -> f64 {
    let bx = b * x;
    d * (c * (bx - e * (bx - bx.atan())).atan()).sin()
}

/// The cosine weighting function of combined slip.
fn weight(b: f64, c: f64, e: f64, x: f64) -> f64 {
    let bx = b * x;
    (c * (bx - e * (bx - bx.atan())).atan()).cos()
}

impl Mf52Tire {
    /// Read a `.tir` file: units checked (SI only), required sections and keys present.
    pub fn from_file(path: &Path) -> Result<Mf52Tire> {
        Mf52Tire::from_tir(&TirFile::read(path)?)
    }

    /// Build from a parsed file.
    pub fn from_tir(tir: &TirFile) -> Result<Mf52Tire> {
        tir.check_units()?;
        for section in [
            "DIMENSION",
            "VERTICAL",
            "LONGITUDINAL_COEFFICIENTS",
            "LATERAL_COEFFICIENTS",
        ] {
            tir.require_section(section)?;
        }
        let tire = Mf52Tire {
            c: Mf52Coefficients::from_tir(tir)?,
            fnomin_n: tir.required_number("VERTICAL", "FNOMIN")?,
            unloaded_radius_m: tir.required_number("DIMENSION", "UNLOADED_RADIUS")?,
            vertical_stiffness_npm: tir.required_number("VERTICAL", "VERTICAL_STIFFNESS")?,
            vertical_damping_nspm: tir.number("VERTICAL_DAMPING")?.unwrap_or(0.0),
            source: tir.source.clone(),
        };
        for (name, v) in [
            ("FNOMIN", tire.fnomin_n),
            ("UNLOADED_RADIUS", tire.unloaded_radius_m),
            ("VERTICAL_STIFFNESS", tire.vertical_stiffness_npm),
            ("LFZO", tire.c.LFZO),
        ] {
            if v <= 0.0 {
                return Err(Error::Invalid(format!(
                    "{}: {name} must be positive, got {v}",
                    tire.source
                )));
            }
        }
        if tire.vertical_damping_nspm < 0.0 {
            return Err(Error::Invalid(format!(
                "{}: VERTICAL_DAMPING must not be negative",
                tire.source
            )));
        }
        Ok(tire)
    }

    /// Scaled nominal load Fz0' = LFZO·FNOMIN, N.
    pub fn fz0_scaled_n(&self) -> f64 {
        self.c.LFZO * self.fnomin_n
    }

    fn pure_slip(&self, fz: f64, kappa: f64, alpha: f64, gamma: f64) -> PureSlip {
        let c = &self.c;
        let fz0 = self.fz0_scaled_n();
        let dfz = (fz - fz0) / fz0;
        // Longitudinal (pure κ).
        let gamma_x = gamma * c.LGAX;
        let shx = (c.PHX1 + c.PHX2 * dfz) * c.LHX;
        let kappa_x = kappa + shx;
        let cx = c.PCX1 * c.LCX;
        let mu_x = (c.PDX1 + c.PDX2 * dfz) * (1.0 - c.PDX3 * gamma_x * gamma_x) * c.LMUX;
        let dx = mu_x * fz;
        let ex = ((c.PEX1 + c.PEX2 * dfz + c.PEX3 * dfz * dfz)
            * (1.0 - c.PEX4 * kappa_x.signum())
            * c.LEX)
            .min(1.0);
        let kx = fz * (c.PKX1 + c.PKX2 * dfz) * (c.PKX3 * dfz).exp() * c.LKX;
        let bx = kx / (cx * dx + 1e-12_f64.copysign(cx * dx));
        let svx = fz * (c.PVX1 + c.PVX2 * dfz) * c.LVX * c.LMUX;
        let fx0 = magic(bx, cx, dx, ex, kappa_x) + svx;
        // Lateral (pure α).
        let gamma_y = gamma * c.LGAY;
        let shy = (c.PHY1 + c.PHY2 * dfz) * c.LHY + c.PHY3 * gamma_y;
        let alpha_y = alpha + shy;
        let cy = c.PCY1 * c.LCY;
        let mu_y = (c.PDY1 + c.PDY2 * dfz) * (1.0 - c.PDY3 * gamma_y * gamma_y) * c.LMUY;
        let dy = mu_y * fz;
        let ey = ((c.PEY1 + c.PEY2 * dfz)
            * (1.0 - (c.PEY3 + c.PEY4 * gamma_y) * alpha_y.signum())
            * c.LEY)
            .min(1.0);
        let ky = c.PKY1
            * fz0
            * (2.0 * (fz / (c.PKY2 * fz0)).atan()).sin()
            * (1.0 - c.PKY3 * gamma_y.abs())
            * c.LKY;
        let by = ky / (cy * dy + 1e-12_f64.copysign(cy * dy));
        let svy =
            fz * ((c.PVY1 + c.PVY2 * dfz) * c.LVY + (c.PVY3 + c.PVY4 * dfz) * gamma_y) * c.LMUY;
        let fy0 = magic(by, cy, dy, ey, alpha_y) + svy;
        PureSlip {
            fx0,
            fy0,
            kx,
            ky,
            mu_y,
            by,
            cy,
            shy,
            svy,
        }
    }

    /// Longitudinal force at zero slip angle and camber, N: Fx0(κ), the combined-slip
    /// weighting Gxa being 1 at α = 0. The plant's fast path for straight driving.
    pub fn longitudinal_force_n(&self, fz_n: f64, kappa: f64) -> f64 {
        if fz_n <= 0.0 {
            return 0.0;
        }
        let c = &self.c;
        let fz0 = self.fz0_scaled_n();
        let dfz = (fz_n - fz0) / fz0;
        let kappa_x = kappa + (c.PHX1 + c.PHX2 * dfz) * c.LHX;
        let cx = c.PCX1 * c.LCX;
        let dx = (c.PDX1 + c.PDX2 * dfz) * c.LMUX * fz_n;
        let ex = ((c.PEX1 + c.PEX2 * dfz + c.PEX3 * dfz * dfz)
            * (1.0 - c.PEX4 * kappa_x.signum())
            * c.LEX)
            .min(1.0);
        let kx = fz_n * (c.PKX1 + c.PKX2 * dfz) * (c.PKX3 * dfz).exp() * c.LKX;
        let bx = kx / (cx * dx + 1e-12_f64.copysign(cx * dx));
        magic(bx, cx, dx, ex, kappa_x) + fz_n * (c.PVX1 + c.PVX2 * dfz) * c.LVX * c.LMUX
    }

    /// Pure-slip forces (Fx0 from κ alone, Fy0 from α alone), N.
    pub fn pure_forces(&self, fz_n: f64, kappa: f64, alpha_rad: f64, gamma_rad: f64) -> (f64, f64) {
        if fz_n <= 0.0 {
            return (0.0, 0.0);
        }
        let p = self.pure_slip(fz_n, kappa, alpha_rad, gamma_rad);
        (p.fx0, p.fy0)
    }

    /// Longitudinal slip stiffness Kx = ∂Fx0/∂κ at κ = 0 and cornering stiffness Ky, N and N/rad.
    pub fn slip_stiffness(&self, fz_n: f64) -> (f64, f64) {
        let p = self.pure_slip(fz_n, 0.0, 0.0, 0.0);
        (p.kx, p.ky)
    }

    /// Peak friction coefficients μx and μy at load `fz_n` and camber 0.
    pub fn peak_friction(&self, fz_n: f64) -> (f64, f64) {
        let c = &self.c;
        let dfz = (fz_n - self.fz0_scaled_n()) / self.fz0_scaled_n();
        (
            (c.PDX1 + c.PDX2 * dfz) * c.LMUX,
            (c.PDY1 + c.PDY2 * dfz) * c.LMUY,
        )
    }

    /// Combined-slip forces and aligning moment at load `fz_n` (N), longitudinal slip
    /// `kappa`, slip angle `alpha_rad` and camber `gamma_rad`. No force in the air.
    pub fn forces(&self, fz_n: f64, kappa: f64, alpha_rad: f64, gamma_rad: f64) -> TireForces {
        if fz_n <= 0.0 {
            return TireForces {
                fx_n: 0.0,
                fy_n: 0.0,
                mz_nm: 0.0,
            };
        }
        let c = &self.c;
        let fz0 = self.fz0_scaled_n();
        let dfz = (fz_n - fz0) / fz0;
        let (alpha, kappa, gamma) = (alpha_rad, kappa, gamma_rad);
        let p = self.pure_slip(fz_n, kappa, alpha, gamma);
        // Combined slip: Fx weighted by Gxa(α), Fy by Gyk(κ) plus κ-induced ply-steer SVyk.
        let bxa = c.RBX1 * (c.RBX2 * kappa).atan().cos() * c.LXAL;
        let cxa = c.RCX1;
        let exa = (c.REX1 + c.REX2 * dfz).min(1.0);
        let shxa = c.RHX1;
        let gxa = weight(bxa, cxa, exa, alpha + shxa) / weight(bxa, cxa, exa, shxa);
        let fx = gxa * p.fx0;
        let byk = c.RBY1 * (c.RBY2 * (alpha - c.RBY3)).atan().cos() * c.LYKA;
        let cyk = c.RCY1;
        let eyk = (c.REY1 + c.REY2 * dfz).min(1.0);
        let shyk = c.RHY1 + c.RHY2 * dfz;
        let gyk = weight(byk, cyk, eyk, kappa + shyk) / weight(byk, cyk, eyk, shyk);
        let dvyk = p.mu_y
            * fz_n
            * (c.RVY1 + c.RVY2 * dfz + c.RVY3 * gamma)
            * (c.RVY4 * alpha).atan().cos();
        let svyk = dvyk * (c.RVY5 * (c.RVY6 * kappa).atan()).sin() * c.LVYKA;
        let fy = gyk * p.fy0 + svyk;
        // Aligning moment: pneumatic trail t and residual torque Mzr at equivalent slip angles.
        let r0 = self.unloaded_radius_m;
        let gamma_z = gamma * c.LGAZ;
        let sht = c.QHZ1 + c.QHZ2 * dfz + (c.QHZ3 + c.QHZ4 * dfz) * gamma_z;
        let alpha_t = alpha + sht;
        let shf = p.shy
            + if p.ky.abs() > 1e-12 {
                p.svy / p.ky
            } else {
                0.0
            };
        let alpha_r = alpha + shf;
        let lky_lmuy = if c.LMUY.abs() > 1e-12 {
            c.LKY / c.LMUY
        } else {
            0.0
        };
        let bt = (c.QBZ1 + c.QBZ2 * dfz + c.QBZ3 * dfz * dfz)
            * (1.0 + c.QBZ4 * gamma_z + c.QBZ5 * gamma_z.abs())
            * lky_lmuy;
        let ct = c.QCZ1;
        let dt = fz_n
            * (c.QDZ1 + c.QDZ2 * dfz)
            * (1.0 + c.QDZ3 * gamma_z + c.QDZ4 * gamma_z * gamma_z)
            * (r0 / fz0)
            * c.LTR;
        let et = ((c.QEZ1 + c.QEZ2 * dfz + c.QEZ3 * dfz * dfz)
            * (1.0 + (c.QEZ4 + c.QEZ5 * gamma_z) * FRAC_2_PI * (bt * ct * alpha_t).atan()))
        .min(1.0);
        let br = c.QBZ9 * lky_lmuy + c.QBZ10 * p.by * p.cy;
        let dr = fz_n
            * ((c.QDZ6 + c.QDZ7 * dfz) * c.LRES + (c.QDZ8 + c.QDZ9 * dfz) * gamma_z)
            * r0
            * c.LMUY;
        let ratio = if p.ky.abs() > 1e-12 { p.kx / p.ky } else { 0.0 };
        let equivalent = |a: f64| {
            let t = a.tan();
            (t * t + ratio * ratio * kappa * kappa).sqrt().atan() * a.signum()
        };
        let alpha_t_eq = equivalent(alpha_t);
        let alpha_r_eq = equivalent(alpha_r);
        let trail = magic_cos(bt, ct, dt, et, alpha_t_eq) * alpha.cos();
        let mzr = dr * (br * alpha_r_eq).atan().cos() * alpha.cos();
        let s = (c.SSZ1 + c.SSZ2 * (fy / fz0) + (c.SSZ3 + c.SSZ4 * dfz) * gamma) * r0 * c.LS;
        let mz = -trail * (fy - svyk) + mzr + s * fx;
        TireForces {
            fx_n: fx,
            fy_n: fy,
            mz_nm: mz,
        }
    }

    /// Vertical tyre force from deflection (m, positive when compressed) and its rate
    /// (m/s), with lift-off: never negative, zero when the tyre leaves the road.
    pub fn vertical_force_n(&self, deflection_m: f64, deflection_rate_mps: f64) -> f64 {
        if deflection_m <= 0.0 {
            return 0.0;
        }
        (self.vertical_stiffness_npm * deflection_m
            + self.vertical_damping_nspm * deflection_rate_mps)
            .max(0.0)
    }

    /// Effective rolling radius at load `fz_n` (MF 5.2: R0 − (Fz0/Cz)(D·atan(B·ρ) + F·ρ),
    /// ρ = Fz/Fz0 the normalised deflection), m.
    pub fn effective_rolling_radius_m(&self, fz_n: f64) -> f64 {
        let c = &self.c;
        let fz0 = self.fnomin_n;
        let rho = fz_n.max(0.0) / fz0;
        self.unloaded_radius_m
            - (fz0 / self.vertical_stiffness_npm)
                * (c.DREFF * (c.BREFF * rho).atan() + c.FREFF * rho)
    }
}

/// The cosine form of the Magic Formula used for the pneumatic trail.
fn magic_cos(b: f64, c: f64, d: f64, e: f64, x: f64) -> f64 {
    let bx = b * x;
    d * (c * (bx - e * (bx - bx.atan())).atan()).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "[UNITS]\nLENGTH='meter'\nFORCE='newton'\nANGLE='radian'\nMASS='kg'\nTIME='second'\n\
        [DIMENSION]\nUNLOADED_RADIUS = 0.3 $ r\n[VERTICAL]\nFNOMIN=4000\nVERTICAL_STIFFNESS=2e5\n\
        [LONGITUDINAL_COEFFICIENTS]\nPCX1=1.6\nPDX1=1\nPKX1=20\n[LATERAL_COEFFICIENTS]\nPCY1=1.3\nPDY1=1\nPKY1=-20\nPKY2=2\n";

    #[test]
    fn comments_quotes_and_shape_parse() {
        let text = format!(
            "{SMALL}[SHAPE]\n{{radial width}}\n 1.0 0.0\n 0.9 1.0\n[MODEL]\nNAME = 'a$b!c' ! note\n"
        );
        let tir = TirFile::parse(&text, Path::new("t.tir")).unwrap();
        assert_eq!(tir.shape, vec![(1.0, 0.0), (0.9, 1.0)]);
        assert_eq!(
            tir.sections["MODEL"]["NAME"].0,
            TirValue::Text("a$b!c".into())
        );
        let tire = Mf52Tire::from_tir(&tir).unwrap();
        assert_eq!(tire.c.LMUX, 1.0, "missing scaling factor defaults to 1");
        assert_eq!(tire.c.RBX1, 0.0, "missing coefficient defaults to 0");
    }

    #[test]
    fn bad_files_name_the_line_or_section() {
        let bad_number = SMALL.replace("PDX1=1", "PDX1=one");
        let err = TirFile::parse(&bad_number, Path::new("t.tir"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 14") && err.contains("PDX1"), "{err}");
        let no_section = SMALL.replace("[VERTICAL]\nFNOMIN=4000\nVERTICAL_STIFFNESS=2e5\n", "");
        let tir = TirFile::parse(&no_section, Path::new("t.tir")).unwrap();
        let err = Mf52Tire::from_tir(&tir).unwrap_err().to_string();
        assert!(err.contains("missing section [VERTICAL]"), "{err}");
        let inch = SMALL.replace("LENGTH='meter'", "LENGTH='inch'");
        let tir = TirFile::parse(&inch, Path::new("t.tir")).unwrap();
        let err = Mf52Tire::from_tir(&tir).unwrap_err().to_string();
        assert!(err.contains("line 2") && err.contains("SI"), "{err}");
        let garbage = SMALL.replace("PCX1=1.6", "PCX1 1.6");
        let err = TirFile::parse(&garbage, Path::new("t.tir"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 13"), "{err}");
    }
}
