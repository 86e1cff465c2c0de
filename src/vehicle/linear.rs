//! The paper's linear 7-DOF full car (heave, roll, pitch, four wheel hops), derived here
//! from the equations of motion rather than copied from the paper's appendix.
//!
//! Generalised coordinates `q = [z_s, φ, θ, z_u,lf, z_u,lr, z_u,rf, z_u,rr]`, deviations
//! from static equilibrium on a flat road at height 0. The corner of wheel i sits at
//! `(x_i, y_i)` and moves by `z_c,i = T_i·q_body` with `T_i = [1, y_i, −x_i]`
//! (CONVENTIONS.md: `z_corner = z_s + y·φ − x·θ`). The suspension pushes the body up by
//! `F_s,i = k_s,i (z_u,i − z_c,i) + c_s,i (ż_u,i − ż_c,i)`; the tyre pushes the wheel up by
//! `k_t,i (z_r,i − z_u,i)`. Hence `M q̈ + C q̇ + K q = K_r r` with
//! `K = Σ_i k_s,i [T_iᵀT_i, −T_iᵀ; −T_i, 1] + diag(0,0,0,k_t)` and `K_r` = k_t on the
//! wheel rows. State `x = [q; q̇]` (14), `ẋ = A x + B r`.
//!
//! [`LinearFullCar::with_extras`] adds what a real car's data sheet gives beyond Table 2
//! ([`LinearExtras`]): anti-roll bars, stiffening the left–right travel difference of an axle
//! (`½ k_arb (δ_l − δ_r)²` with travel `δ_i = z_u,i − z_c,i`), and tyre damping
//! `c_t (ṙ_i − ż_u,i)`, which makes the road's rate an input: `ẋ = A x + B r + B_ṙ ṙ`.
//! `vehicle/linearise.rs` derives them from a nonlinear plant's configuration.

use super::params::VehicleParams;
use crate::wheel::{PerWheel, Wheel};
use nalgebra::{DMatrix, SMatrix, SVector};

/// Number of generalised coordinates.
pub const NQ: usize = 7;
/// Number of states.
pub const NX: usize = 14;
/// Index of heave in `q`.
pub const ZS: usize = 0;
/// Index of roll in `q`.
pub const ROLL: usize = 1;
/// Index of pitch in `q`.
pub const PITCH: usize = 2;

/// The body's height at a corner (x_m, y_m) from the first three entries of `q` (heave,
/// roll, pitch), small angles: `z_corner = z_s + y·φ − x·θ` (CONVENTIONS.md). With the
/// rates `q̇` it gives the corner's vertical speed.
pub fn corner_height(q: &[f64], x_m: f64, y_m: f64) -> f64 {
    q[ZS] + y_m * q[ROLL] - x_m * q[PITCH]
}

/// The corner-height row `[1, y, −x]` of [`corner_height`], for the model's matrices.
pub fn corner_row(x_m: f64, y_m: f64) -> [f64; 3] {
    [1.0, y_m, -x_m]
}

/// Index of the unsprung mass of `wheel` in `q`.
pub fn zu_index(wheel: Wheel) -> usize {
    3 + wheel.index()
}

/// What a linear model contains beyond the paper's Table 2 car (all zero for it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinearExtras {
    /// Anti-roll bar rates (front, rear), N/m of an axle's left–right travel difference.
    pub anti_roll_npm: [f64; 2],
    /// Tyre vertical damping, N·s/m, on the rate `ṙ − ż_u` (the same for every wheel).
    pub tire_damping_nspm: f64,
}

/// Matrices of the linear full car.
#[derive(Debug, Clone)]
pub struct LinearFullCar {
    /// Mass matrix (diagonal), kg and kg·m².
    pub mass: SMatrix<f64, NQ, NQ>,
    /// Stiffness matrix.
    pub stiffness: SMatrix<f64, NQ, NQ>,
    /// Damping matrix.
    pub damping: SMatrix<f64, NQ, NQ>,
    /// Road-height input matrix (tyre stiffness on the wheel rows).
    pub road_stiffness: SMatrix<f64, NQ, 4>,
    /// Continuous state matrix A.
    pub a: SMatrix<f64, NX, NX>,
    /// Continuous input matrix B (road heights in wheel order).
    pub b: SMatrix<f64, NX, 4>,
    /// Road-rate input matrix (tyre damping on the wheel rows).
    pub road_damping: SMatrix<f64, NQ, 4>,
    /// Continuous input matrix of the road rates ṙ (zero without tyre damping).
    pub b_rate: SMatrix<f64, NX, 4>,
    /// What the model holds beyond Table 2.
    pub extras: LinearExtras,
    /// M⁻¹ (diagonal).
    mass_inv: SMatrix<f64, NQ, NQ>,
    /// Tyre stiffness per wheel, N/m.
    pub tire_stiffness_npm: PerWheel<f64>,
    /// Static total tyre force per wheel, N.
    pub static_force_n: PerWheel<f64>,
}

/// How the road input behaves between samples in the exact discretisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hold {
    /// Zero-order hold: input constant over a step (the paper).
    Zoh,
    /// First-order hold: input linear between samples.
    Foh,
}

/// Exact discrete form: `x_{k+1} = Φ x_k + Γ0 r_k + Γ1 r_{k+1}`.
#[derive(Debug, Clone)]
pub struct DiscreteModel {
    pub phi: SMatrix<f64, NX, NX>,
    pub gamma0: SMatrix<f64, NX, 4>,
    pub gamma1: SMatrix<f64, NX, 4>,
}

impl LinearFullCar {
    /// The paper's Table 2 car from validated parameters (no anti-roll bars, no tyre
    /// damping).
    pub fn new(p: &VehicleParams) -> Self {
        Self::with_extras(p, LinearExtras::default())
    }

    /// The car of `p` with anti-roll bars and tyre damping (module docs).
    pub fn with_extras(p: &VehicleParams, extras: LinearExtras) -> Self {
        let mut mass = SMatrix::<f64, NQ, NQ>::zeros();
        mass[(ZS, ZS)] = p.sprung_mass_kg;
        mass[(ROLL, ROLL)] = p.roll_inertia_kgm2;
        mass[(PITCH, PITCH)] = p.pitch_inertia_kgm2;
        let mut stiffness = SMatrix::<f64, NQ, NQ>::zeros();
        let mut damping = SMatrix::<f64, NQ, NQ>::zeros();
        let mut road_stiffness = SMatrix::<f64, NQ, 4>::zeros();
        let mut road_damping = SMatrix::<f64, NQ, 4>::zeros();
        for w in Wheel::ALL {
            let axle = p.axle(w);
            let u = zu_index(w);
            mass[(u, u)] = axle.unsprung_mass_kg;
            let t = corner_row(p.corner_x_m(w), p.corner_y_m(w));
            for (matrix, rate) in [
                (&mut stiffness, axle.spring_stiffness_npm),
                (&mut damping, axle.damping_nspm),
            ] {
                for i in 0..3 {
                    for j in 0..3 {
                        matrix[(i, j)] += rate * t[i] * t[j];
                    }
                    matrix[(i, u)] -= rate * t[i];
                    matrix[(u, i)] -= rate * t[i];
                }
                matrix[(u, u)] += rate;
            }
            stiffness[(u, u)] += axle.tire_stiffness_npm;
            road_stiffness[(u, w.index())] = axle.tire_stiffness_npm;
            damping[(u, u)] += extras.tire_damping_nspm;
            road_damping[(u, w.index())] = extras.tire_damping_nspm;
        }
        // Anti-roll bars: k_arb (s_l − s_r)ᵀ(s_l − s_r), s_i the travel row (δ_i = s_i·q).
        for (k_arb, left, right) in [
            (extras.anti_roll_npm[0], Wheel::Lf, Wheel::Rf),
            (extras.anti_roll_npm[1], Wheel::Lr, Wheel::Rr),
        ] {
            let travel_row = |w: Wheel| {
                let t = corner_row(p.corner_x_m(w), p.corner_y_m(w));
                let mut s = SVector::<f64, NQ>::zeros();
                for i in 0..3 {
                    s[i] = -t[i];
                }
                s[zu_index(w)] = 1.0;
                s
            };
            let diff = travel_row(left) - travel_row(right);
            stiffness += diff * diff.transpose() * k_arb;
        }
        let mass_inv = SMatrix::<f64, NQ, NQ>::from_diagonal(&mass.diagonal().map(|m| 1.0 / m));
        let mut a = SMatrix::<f64, NX, NX>::zeros();
        a.fixed_view_mut::<NQ, NQ>(0, NQ).fill_with_identity();
        a.fixed_view_mut::<NQ, NQ>(NQ, 0)
            .copy_from(&(-mass_inv * stiffness));
        a.fixed_view_mut::<NQ, NQ>(NQ, NQ)
            .copy_from(&(-mass_inv * damping));
        let mut b = SMatrix::<f64, NX, 4>::zeros();
        b.fixed_view_mut::<NQ, 4>(NQ, 0)
            .copy_from(&(mass_inv * road_stiffness));
        let mut b_rate = SMatrix::<f64, NX, 4>::zeros();
        b_rate
            .fixed_view_mut::<NQ, 4>(NQ, 0)
            .copy_from(&(mass_inv * road_damping));
        LinearFullCar {
            mass,
            stiffness,
            damping,
            road_stiffness,
            a,
            b,
            road_damping,
            b_rate,
            extras,
            mass_inv,
            tire_stiffness_npm: PerWheel::from_fn(|w| p.axle(w).tire_stiffness_npm),
            static_force_n: p.static_tire_force_n(),
        }
    }

    /// State derivative for road heights `road_m` (wheel order) on a road whose rate ṙ is
    /// zero (or a model without tyre damping).
    pub fn derivative(&self, x: &SVector<f64, NX>, road_m: &SVector<f64, 4>) -> SVector<f64, NX> {
        self.a * x + self.b * road_m
    }

    /// State derivative for road heights `road_m` and their rates `road_rate_mps`.
    pub fn derivative_with_rate(
        &self,
        x: &SVector<f64, NX>,
        road_m: &SVector<f64, 4>,
        road_rate_mps: &SVector<f64, 4>,
    ) -> SVector<f64, NX> {
        self.a * x + self.b * road_m + self.b_rate * road_rate_mps
    }

    /// Generalised accelerations q̈ for state `x` and road heights `road_m` (ṙ = 0).
    pub fn accelerations(
        &self,
        x: &SVector<f64, NX>,
        road_m: &SVector<f64, 4>,
    ) -> SVector<f64, NQ> {
        self.accelerations_with_rate(x, road_m, &SVector::zeros())
    }

    /// Generalised accelerations q̈ for state `x`, road heights and road rates.
    pub fn accelerations_with_rate(
        &self,
        x: &SVector<f64, NX>,
        road_m: &SVector<f64, 4>,
        road_rate_mps: &SVector<f64, 4>,
    ) -> SVector<f64, NQ> {
        let q = x.fixed_rows::<NQ>(0);
        let qd = x.fixed_rows::<NQ>(NQ);
        self.mass_inv
            * (self.road_stiffness * road_m + self.road_damping * road_rate_mps
                - self.stiffness * q
                - self.damping * qd)
    }

    /// The state at rest on constant road heights `road_m`: K q = K_r r, q̇ = 0.
    pub fn settled_state(&self, road_m: &SVector<f64, 4>) -> SVector<f64, NX> {
        let q = self
            .stiffness
            .lu()
            .solve(&(self.road_stiffness * road_m))
            .expect("the stiffness matrix of a car with positive springs is invertible");
        let mut x = SVector::<f64, NX>::zeros();
        x.fixed_rows_mut::<NQ>(0).copy_from(&q);
        x
    }

    /// Total tyre normal forces: static share + k_t (z_r − z_u), N (may go negative: the
    /// linear model has no lift-off); ṙ = 0.
    pub fn tire_forces_n(&self, x: &SVector<f64, NX>, road_m: &SVector<f64, 4>) -> PerWheel<f64> {
        self.tire_forces_with_rate_n(x, road_m, &SVector::zeros())
    }

    /// Total tyre normal forces with tyre damping: static share + k_t (z_r − z_u) +
    /// c_t (ṙ − ż_u), N.
    pub fn tire_forces_with_rate_n(
        &self,
        x: &SVector<f64, NX>,
        road_m: &SVector<f64, 4>,
        road_rate_mps: &SVector<f64, 4>,
    ) -> PerWheel<f64> {
        PerWheel::from_fn(|w| {
            let (i, u) = (w.index(), zu_index(w));
            self.static_force_n[w]
                + self.tire_stiffness_npm[w] * (road_m[i] - x[u])
                + self.extras.tire_damping_nspm * (road_rate_mps[i] - x[NQ + u])
        })
    }

    /// Exact discretisation at step `dt_s` with the matrix exponential of an augmented
    /// matrix (Van Loan): ZOH `[[A, B], [0, 0]]`, FOH `[[A, B, 0], [0, 0, I], [0, 0, 0]]`.
    /// With tyre damping the road rate over a step is taken as `(r_{k+1} − r_k)/T` (exact
    /// for FOH, whose road is linear between samples), its input matrix `∫e^{Aτ}dτ·B_ṙ`
    /// from a third block `[.., B_ṙ, ..]` of the same exponential.
    pub fn discretize(&self, dt_s: f64, hold: Hold) -> DiscreteModel {
        let n = NX + 12;
        let mut aug = DMatrix::<f64>::zeros(n, n);
        aug.view_mut((0, 0), (NX, NX)).copy_from(&(self.a * dt_s));
        aug.view_mut((0, NX), (NX, 4)).copy_from(&(self.b * dt_s));
        aug.view_mut((NX, NX + 4), (4, 4)).fill_with_identity();
        aug.view_mut((0, NX + 8), (NX, 4))
            .copy_from(&(self.b_rate * dt_s));
        let e = aug.exp();
        let phi = SMatrix::<f64, NX, NX>::from_fn(|i, j| e[(i, j)]);
        let g1 = SMatrix::<f64, NX, 4>::from_fn(|i, j| e[(i, NX + j)]);
        let g_rate = SMatrix::<f64, NX, 4>::from_fn(|i, j| e[(i, NX + 8 + j)]) / dt_s;
        let model = self.discretize_heights(phi, g1, &e, hold);
        DiscreteModel {
            gamma0: model.gamma0 - g_rate,
            gamma1: model.gamma1 + g_rate,
            ..model
        }
    }

    fn discretize_heights(
        &self,
        phi: SMatrix<f64, NX, NX>,
        g1: SMatrix<f64, NX, 4>,
        e: &DMatrix<f64>,
        hold: Hold,
    ) -> DiscreteModel {
        match hold {
            Hold::Zoh => DiscreteModel {
                phi,
                gamma0: g1,
                gamma1: SMatrix::zeros(),
            },
            Hold::Foh => {
                // x(T) = Φx + G1 r_k + G2 (r_{k+1} − r_k), with G2 the (1,3) block
                // (the scaled augmentation already divides by T).
                let g2 = SMatrix::<f64, NX, 4>::from_fn(|i, j| e[(i, NX + 4 + j)]);
                DiscreteModel {
                    phi,
                    gamma0: g1 - g2,
                    gamma1: g2,
                }
            }
        }
    }
}
