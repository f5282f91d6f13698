//! Lateral linear MPC, after Autoware's `mpc_lateral_controller`: a kinematic
//! bicycle error model with first-order steering lag, linearised around the
//! path curvature, discretised with the bilinear (Tustin) transform, condensed
//! over the horizon into a QP in the steering commands
//!
//!   min_U  ½ Uᵀ H U + fᵀ U    s.t.  |u_k| <= δ_max,  |u_k − u_{k−1}| <= rate·Δt
//!
//! with cost J = Σ Eᵀ Q E + Σ W_s (Δu/Δt)² + ρ Σ (u − u_ff)², Q = diag(W_l, W_h v²),
//! and solved with clarabel. The QP's sparsity pattern is built once; every
//! tick only its values are refilled.

use std::time::{Duration, Instant};

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use thiserror::Error;

use super::{Chassis, MpcSettings, SteeringLimits};
use crate::domain::ActionMatrix;

#[derive(Debug, Error)]
pub enum MpcError {
    #[error("MPC input is not finite ({0})")]
    NonFinite(&'static str),
    #[error("MPC needs {expected} curvature samples, got {got}")]
    Horizon { expected: usize, got: usize },
    #[error("QP solver could not be set up: {0}")]
    Setup(String),
    #[error("QP solver ended with status {0:?}")]
    NotSolved(SolverStatus),
}

/// The lateral error state the MPC starts from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LateralError {
    /// Lateral offset from the path, m, positive to the left.
    pub e_y: f64,
    /// Heading minus path heading, rad.
    pub e_psi: f64,
    /// Measured road-wheel angle, rad.
    pub steer: f64,
    /// Steering command sent last tick, rad (the start of the rate constraint).
    pub last_command: f64,
}

/// The linear model x = [e_y, e_psi, δ], u = δ_cmd. The yaw rate a road-wheel
/// angle gives is the steady-state one, v δ / (L + K v²): the kinematic model
/// with the tyres' understeer, which a curve otherwise turns into a lateral
/// error that only the W_l feedback removes (the slacker the weights, the larger).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LateralModel {
    pub chassis: Chassis,
    pub steer_tau_s: f64,
    pub step_s: f64,
}

impl LateralModel {
    /// Discrete (Ad, Bd, M) at speed v, where the curvature disturbance of step k
    /// enters as M·[0, −v κ_k, 0]ᵀ·Δt.
    pub(crate) fn discrete(&self, v: f64) -> (Matrix3<f64>, Vector3<f64>, Matrix3<f64>) {
        let h = self.step_s;
        let a = Matrix3::new(
            0.0,
            v,
            0.0, //
            0.0,
            0.0,
            v / self.chassis.effective_wheelbase(v), //
            0.0,
            0.0,
            -1.0 / self.steer_tau_s,
        );
        let b = Vector3::new(0.0, 0.0, 1.0 / self.steer_tau_s);
        let i = Matrix3::identity();
        // (I − A h/2) is upper triangular with a positive diagonal: always invertible.
        let m = (i - a * (h / 2.0)).try_inverse().unwrap_or(i);
        (m * (i + a * (h / 2.0)), m * b * h, m)
    }
}

/// A condensed QP in the form both clarabel and OSQP take: ½xᵀPx + qᵀx with
/// A x <= b. P is the upper triangle in CSC form.
#[derive(Debug, Clone)]
pub struct CondensedQp {
    pub n: usize,
    pub p_colptr: Vec<usize>,
    pub p_rowval: Vec<usize>,
    pub p_nzval: Vec<f64>,
    pub q: Vec<f64>,
    pub a_colptr: Vec<usize>,
    pub a_rowval: Vec<usize>,
    pub a_nzval: Vec<f64>,
    pub b: Vec<f64>,
    /// Free response of [e_y, e_psi] over the horizon (for predictions).
    y_free: DVector<f64>,
    /// Map from U to [e_y, e_psi] over the horizon.
    g: DMatrix<f64>,
    /// The first command's bounds: the angle at this speed, and the span
    /// the rate allows within one control period around the last command.
    first: (f64, f64, f64),
}

impl CondensedQp {
    pub fn m(&self) -> usize {
        self.b.len()
    }
}

#[derive(Debug, Clone)]
pub struct MpcSolution {
    /// Road-wheel steering command for this tick, rad.
    pub steer_cmd: f64,
    /// Predicted lateral error over the horizon, m.
    pub predicted_e_y: Vec<f64>,
    pub iterations: u32,
    pub solve_time: Duration,
}

pub struct LateralMpc {
    model: LateralModel,
    horizon: usize,
    steer_input_weight: f64,
    terminal_factor: f64,
    steering: SteeringLimits,
    /// How long the first command is held before the next solve, s: its
    /// rate bound is this long (the control period), not a whole step.
    first_move_s: f64,
    solver: Option<DefaultSolver<f64>>,
}

impl LateralMpc {
    pub fn new(settings: &MpcSettings, chassis: &Chassis) -> LateralMpc {
        LateralMpc {
            model: LateralModel {
                chassis: *chassis,
                steer_tau_s: settings.steer_tau_s,
                step_s: settings.step_s,
            },
            horizon: settings.horizon,
            steer_input_weight: settings.steer_input_weight,
            terminal_factor: settings.terminal_weight_factor,
            steering: SteeringLimits::actuator(chassis),
            first_move_s: settings.step_s,
            solver: None,
        }
    }

    /// Plans within these steering bounds (the safety layer's), the first
    /// command moving no more than the rate allows in `first_move_s`.
    pub fn with_limits(mut self, steering: SteeringLimits, first_move_s: f64) -> LateralMpc {
        self.steering = steering;
        self.first_move_s = first_move_s.clamp(1e-3, self.model.step_s);
        self
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    pub(crate) fn step_s(&self) -> f64 {
        self.model.step_s
    }

    /// Builds the QP for one tick. `curvature[k]` is the path curvature the car
    /// will be on at prediction step k (1/m, positive to the left).
    pub fn condense(
        &self,
        err: &LateralError,
        speed: f64,
        curvature: &[f64],
        m: &ActionMatrix,
    ) -> Result<CondensedQp, MpcError> {
        let n = self.horizon;
        if curvature.len() != n {
            return Err(MpcError::Horizon {
                expected: n,
                got: curvature.len(),
            });
        }
        let inputs = [err.e_y, err.e_psi, err.steer, err.last_command, speed];
        if inputs.iter().any(|v| !v.is_finite()) || curvature.iter().any(|k| !k.is_finite()) {
            return Err(MpcError::NonFinite("state, speed or curvature"));
        }
        // At a standstill the error model has no authority; a small floor keeps
        // the QP well posed and the steering still (the rate term dominates).
        let v = speed.max(0.5);
        let (y_free, g) = self.prediction(err, v, curvature);
        let (hmat, f) = self.cost(err, v, curvature, m, &y_free, &g);
        let (p_colptr, p_rowval, p_nzval) = upper_triangle_csc(&hmat);
        let (a_colptr, a_rowval, a_nzval) = box_and_rate_rows(n);
        // The bounds of the speed now: over the horizon the car slows for a
        // curve or speeds up a little, and the bounds move with it; the
        // next solve has the next speed's.
        let bounds = self.steering.at(speed);
        let max_steer = bounds.angle_rad;
        let du = bounds.rate_rad_s * self.model.step_s;
        let du0 = bounds.rate_rad_s * self.first_move_s;
        let u_prev = err.last_command.clamp(-max_steer, max_steer);
        let mut b = vec![0.0; 4 * n];
        for k in 0..n {
            b[k] = max_steer;
            b[n + k] = max_steer;
            let du_k = if k == 0 { du0 } else { du };
            b[2 * n + k] = du_k + if k == 0 { u_prev } else { 0.0 };
            b[3 * n + k] = du_k - if k == 0 { u_prev } else { 0.0 };
        }
        Ok(CondensedQp {
            n,
            p_colptr,
            p_rowval,
            p_nzval,
            q: f.as_slice().to_vec(),
            a_colptr,
            a_rowval,
            a_nzval,
            b,
            y_free,
            g,
            first: (max_steer, u_prev - du0, u_prev + du0),
        })
    }

    /// The prediction over the horizon: the free response (U = 0) of
    /// (e_y, e_psi) at every step, and G, the response to each future
    /// steering command (impulse responses Ad^i Bd, lower block-triangular).
    fn prediction(
        &self,
        err: &LateralError,
        v: f64,
        curvature: &[f64],
    ) -> (DVector<f64>, DMatrix<f64>) {
        let n = self.horizon;
        let h = self.model.step_s;
        let (ad, bd, mw) = self.model.discrete(v);
        let mut y_free = DVector::zeros(2 * n);
        let mut x = Vector3::new(err.e_y, err.e_psi, err.steer);
        for k in 0..n {
            let w = mw * Vector3::new(0.0, -v * curvature[k], 0.0) * h;
            x = ad * x + w;
            y_free[2 * k] = x[0];
            y_free[2 * k + 1] = x[1];
        }
        let mut impulse = Vec::with_capacity(n);
        let mut gi = bd;
        for _ in 0..n {
            impulse.push(gi);
            gi = ad * gi;
        }
        let mut g = DMatrix::zeros(2 * n, n);
        for k in 0..n {
            for j in 0..=k {
                let r = impulse[k - j];
                g[(2 * k, j)] = r[0];
                g[(2 * k + 1, j)] = r[1];
            }
        }
        (y_free, g)
    }

    /// The QP's cost ½UᵀHU + fᵀU from the matrix' weights: tracking
    /// (W_l, W_h), the steering rate (W_s) and a small pull toward the
    /// curvature's feed-forward angle.
    fn cost(
        &self,
        err: &LateralError,
        v: f64,
        curvature: &[f64],
        m: &ActionMatrix,
        y_free: &DVector<f64>,
        g: &DMatrix<f64>,
    ) -> (DMatrix<f64>, DVector<f64>) {
        let n = self.horizon;
        let h = self.model.step_s;
        let l = self.model.chassis.effective_wheelbase(v);
        // W_h weighs the lateral speed the heading error causes, (v e_psi)²,
        // as Autoware's mpc_weight_heading_error_squared_vel does: a plain
        // weight on e_psi² (radians) is negligible against W_l's metres at
        // road speeds, and it is the lateral speed that makes the car weave.
        let heading_scale = v * v;
        let mut qdiag = DVector::zeros(2 * n);
        for k in 0..n {
            let f = if k == n - 1 {
                self.terminal_factor
            } else {
                1.0
            };
            qdiag[2 * k] = m.w_lat * f;
            qdiag[2 * k + 1] = m.w_heading * heading_scale * f;
        }
        let rate_w = m.w_steer / (h * h);
        let rho = self.steer_input_weight;

        let qg = DMatrix::from_fn(2 * n, n, |i, j| qdiag[i] * g[(i, j)]);
        let mut hmat = g.transpose() * &qg;
        for i in 0..n {
            hmat[(i, i)] += rho + rate_w * if i + 1 < n { 2.0 } else { 1.0 };
            if i + 1 < n {
                hmat[(i, i + 1)] -= rate_w;
                hmat[(i + 1, i)] -= rate_w;
            }
        }
        hmat *= 2.0;
        let mut f = qg.transpose() * y_free;
        for k in 0..n {
            let u_ff = (l * curvature[k]).atan();
            f[k] -= rho * u_ff;
        }
        f[0] -= rate_w * err.last_command;
        f *= 2.0;
        (hmat, f)
    }

    fn settings() -> DefaultSettings<f64> {
        DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(100)
            .build()
            .unwrap_or_default()
    }

    /// Solves one condensed QP, reusing the solver (and its symbolic
    /// factorisation) from the previous tick.
    pub fn solve_condensed(&mut self, qp: &CondensedQp) -> Result<MpcSolution, MpcError> {
        let started = Instant::now();
        let solver = match self.solver.as_mut() {
            Some(s) => {
                s.update_P(&qp.p_nzval)
                    .map_err(|e| MpcError::Setup(e.to_string()))?;
                s.update_q(&qp.q)
                    .map_err(|e| MpcError::Setup(e.to_string()))?;
                s.update_b(&qp.b)
                    .map_err(|e| MpcError::Setup(e.to_string()))?;
                s
            }
            None => {
                let p = CscMatrix::new(
                    qp.n,
                    qp.n,
                    qp.p_colptr.clone(),
                    qp.p_rowval.clone(),
                    qp.p_nzval.clone(),
                );
                let a = CscMatrix::new(
                    qp.m(),
                    qp.n,
                    qp.a_colptr.clone(),
                    qp.a_rowval.clone(),
                    qp.a_nzval.clone(),
                );
                let cones: [SupportedConeT<f64>; 1] = [NonnegativeConeT(qp.m())];
                let s = DefaultSolver::new(&p, &qp.q, &a, &qp.b, &cones, Self::settings())
                    .map_err(|e| MpcError::Setup(format!("{e:?}")))?;
                self.solver.insert(s)
            }
        };
        solver.solve();
        let status = solver.solution.status;
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            return Err(MpcError::NotSolved(status));
        }
        let u = &solver.solution.x;
        let uvec = DVector::from_column_slice(u);
        let y = &qp.y_free + &qp.g * &uvec;
        // The interior-point answer meets its bounds to a tolerance; the
        // command sent meets them exactly.
        let (max_steer, lo, hi) = qp.first;
        Ok(MpcSolution {
            steer_cmd: u[0].clamp(lo, hi).clamp(-max_steer, max_steer),
            predicted_e_y: (0..qp.n).map(|k| y[2 * k]).collect(),
            iterations: solver.solution.iterations,
            solve_time: started.elapsed(),
        })
    }

    /// One MPC tick: steering command for the current error state.
    pub fn solve(
        &mut self,
        err: &LateralError,
        speed: f64,
        curvature: &[f64],
        m: &ActionMatrix,
    ) -> Result<MpcSolution, MpcError> {
        let qp = self.condense(err, speed, curvature, m)?;
        self.solve_condensed(&qp)
    }
}

/// A CSC matrix as clarabel takes it: column pointers, row indices, values.
type Csc = (Vec<usize>, Vec<usize>, Vec<f64>);

/// The dense upper triangle of `h`, column by column.
fn upper_triangle_csc(h: &DMatrix<f64>) -> Csc {
    let n = h.ncols();
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(n * (n + 1) / 2);
    let mut nzval = Vec::with_capacity(n * (n + 1) / 2);
    colptr.push(0);
    for j in 0..n {
        for i in 0..=j {
            rowval.push(i);
            nzval.push(h[(i, j)]);
        }
        colptr.push(rowval.len());
    }
    (colptr, rowval, nzval)
}

/// A = [I; −I; D; −D] (4n × n), D the first-difference matrix: the steering
/// angle's box and its rate, each side as a row of `A U ≤ b`.
fn box_and_rate_rows(n: usize) -> Csc {
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..n {
        let mut push = |row: usize, v: f64| {
            rowval.push(row);
            nzval.push(v);
        };
        push(j, 1.0);
        push(n + j, -1.0);
        push(2 * n + j, 1.0);
        if j + 1 < n {
            push(2 * n + j + 1, -1.0);
        }
        push(3 * n + j, -1.0);
        if j + 1 < n {
            push(3 * n + j + 1, 1.0);
        }
        colptr.push(rowval.len());
    }
    (colptr, rowval, nzval)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControllerConfig;
    use crate::policy::Ranges;

    fn chassis() -> Chassis {
        crate::sim::VehicleParams::shipped().unwrap().chassis()
    }

    fn mpc() -> LateralMpc {
        let c = ControllerConfig::shipped().unwrap();
        LateralMpc::new(&c.mpc, &chassis())
    }

    fn default_matrix() -> ActionMatrix {
        Ranges::shipped().unwrap().default_matrix()
    }

    #[test]
    fn zero_error_on_a_straight_road_needs_no_steering() {
        let mut c = mpc();
        let err = LateralError {
            e_y: 0.0,
            e_psi: 0.0,
            steer: 0.0,
            last_command: 0.0,
        };
        let s = c
            .solve(&err, 13.89, &vec![0.0; c.horizon()], &default_matrix())
            .unwrap();
        assert!(s.steer_cmd.abs() < 1e-6, "{}", s.steer_cmd);
    }

    #[test]
    fn steers_back_toward_the_path() {
        let mut c = mpc();
        // Car 0.5 m left of the path: steer right (negative).
        let err = LateralError {
            e_y: 0.5,
            e_psi: 0.0,
            steer: 0.0,
            last_command: 0.0,
        };
        let s = c
            .solve(&err, 10.0, &vec![0.0; c.horizon()], &default_matrix())
            .unwrap();
        assert!(s.steer_cmd < 0.0);
        assert!(
            s.predicted_e_y.last().unwrap().abs() < 0.1,
            "{:?}",
            s.predicted_e_y.last()
        );
    }

    #[test]
    fn respects_rate_and_angle_limits() {
        let mut c = mpc();
        let mut m = default_matrix();
        m.w_lat = 5.0;
        m.w_steer = 0.05;
        let err = LateralError {
            e_y: 3.0,
            e_psi: 0.3,
            steer: 0.0,
            last_command: 0.0,
        };
        let s = c.solve(&err, 10.0, &vec![0.0; c.horizon()], &m).unwrap();
        assert!(
            s.steer_cmd.abs() <= 0.4 * 0.1 + 1e-6,
            "rate limit: {}",
            s.steer_cmd
        );
    }

    #[test]
    fn plans_within_the_speed_dependent_bounds_it_is_given() {
        use crate::control::{LateralLimits, SteeringLimits};
        let c = ControllerConfig::shipped().unwrap();
        let limits = SteeringLimits::new(
            &chassis(),
            LateralLimits {
                accel_mps2: 3.59,
                jerk_mps3: Some(3.59),
            },
        );
        let mut mpc = LateralMpc::new(&c.mpc, &chassis()).with_limits(limits, 0.02);
        let mut m = default_matrix();
        m.w_lat = 5.0;
        m.w_steer = 0.05;
        let v = 50.0 / 3.6;
        let b = limits.at(v);
        // Far off the path: the answer sits on the per-period rate bound.
        let mut last = 0.0;
        for _ in 0..200 {
            let err = LateralError {
                e_y: 3.0,
                e_psi: 0.0,
                steer: last,
                last_command: last,
            };
            let s = mpc.solve(&err, v, &vec![0.0; mpc.horizon()], &m).unwrap();
            assert!((s.steer_cmd - last).abs() <= b.rate_rad_s * 0.02 + 1e-12);
            assert!(s.steer_cmd.abs() <= b.angle_rad + 1e-12);
            last = s.steer_cmd;
        }
        assert!(last < -0.02, "steers back toward the path: {last}");
    }

    #[test]
    fn feeds_forward_a_curve_with_the_understeer() {
        let mut c = mpc();
        let k: f64 = 1.0 / 23.89;
        let kinematic = (2.79 * k).atan();
        let ff = (chassis().effective_wheelbase(8.33) * k).atan();
        // The RX450h understeers: 0.0019 rad/(m/s²) at 2.9 m/s² is 0.006 rad more.
        assert!(ff - kinematic > 0.004, "{ff} vs {kinematic}");
        let err = LateralError {
            e_y: 0.0,
            e_psi: 0.0,
            steer: ff,
            last_command: ff,
        };
        let s = c
            .solve(&err, 8.33, &vec![k; c.horizon()], &default_matrix())
            .unwrap();
        assert!((s.steer_cmd - ff).abs() < 0.002, "{} vs {ff}", s.steer_cmd);
    }

    #[test]
    fn the_heading_weight_counts_the_lateral_speed_it_causes() {
        // W_h weighs (v e_psi)²: the same heading error costs four times as
        // much at twice the speed. The W_h part of the QP's first diagonal
        // entry also grows with the model's gain from steering to heading
        // (v / L_eff, squared); divided by that, what is left is the v².
        let err = LateralError {
            e_y: 0.0,
            e_psi: 0.05,
            steer: 0.0,
            last_command: 0.0,
        };
        let c = mpc();
        let straight = vec![0.0; c.horizon()];
        let mut heading_only = default_matrix();
        heading_only.w_lat = 0.0;
        heading_only.w_heading = 1.0;
        let mut none = heading_only;
        none.w_heading = 0.0;
        let share = |v: f64| {
            let with = c.condense(&err, v, &straight, &heading_only).unwrap();
            let without = c.condense(&err, v, &straight, &none).unwrap();
            with.p_nzval[0] - without.p_nzval[0]
        };
        let (slow, fast) = (share(5.0), share(10.0));
        // The impulse response of e_psi to u grows with v / L_eff too.
        let gain = |v: f64| v / chassis().effective_wheelbase(v);
        let ratio = fast / slow / (gain(10.0) / gain(5.0)).powi(2);
        assert!((ratio - 4.0).abs() < 1e-6, "{ratio}");
    }

    #[test]
    fn rejects_non_finite_input_and_wrong_horizon() {
        let mut c = mpc();
        let err = LateralError {
            e_y: f64::NAN,
            e_psi: 0.0,
            steer: 0.0,
            last_command: 0.0,
        };
        assert!(matches!(
            c.solve(&err, 10.0, &vec![0.0; c.horizon()], &default_matrix()),
            Err(MpcError::NonFinite(_))
        ));
        let ok = LateralError {
            e_y: 0.0,
            e_psi: 0.0,
            steer: 0.0,
            last_command: 0.0,
        };
        assert!(matches!(
            c.solve(&ok, 10.0, &[0.0; 3], &default_matrix()),
            Err(MpcError::Horizon { .. })
        ));
    }

    #[test]
    fn reused_solver_gives_the_same_answer_as_a_fresh_one() {
        // Equal to the interior-point tolerance (the rate bound is active here).
        let err = LateralError {
            e_y: 0.3,
            e_psi: -0.05,
            steer: 0.01,
            last_command: 0.02,
        };
        let curv = vec![0.02; 50];
        let mut warm = mpc();
        let mut tmp = err;
        tmp.e_y = -1.0;
        warm.solve(&tmp, 12.0, &curv, &default_matrix()).unwrap();
        let a = warm.solve(&err, 10.0, &curv, &default_matrix()).unwrap();
        let b = mpc().solve(&err, 10.0, &curv, &default_matrix()).unwrap();
        assert!(
            (a.steer_cmd - b.steer_cmd).abs() < 1e-4,
            "{} vs {}",
            a.steer_cmd,
            b.steer_cmd
        );
    }
}
