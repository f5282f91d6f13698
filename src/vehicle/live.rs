//! The live control loop: a fixed-rate loop that reads the latest feedback
//! frames, runs planner + PID + MPC with the action matrix in force (read from
//! a watch channel, never waiting on a model), sends the commands through the
//! safety layer, and watches the link: no feedback for 3 periods is a
//! controlled stop, a driver override is a takeover.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::sync::watch;

use super::SafetyLayer;
use crate::can::transport::CanTransport;
use crate::can::{CanFrame, Dbc, FrameCheck, RxChecker, format_line};
use crate::control::{ControllerConfig, MotionController, PlannerSettings, RoadEstimate};
use crate::domain::ActionMatrix;
use crate::policy::Envelope;
use crate::sim::{Perceived, Perception, ROUTE_END_MARGIN_M, Readings, Scenario, VehicleParams};

/// Feedback periods without a valid frame before the controlled stop.
pub(crate) const WATCHDOG_PERIODS: u64 = 3;
/// Deceleration of the controlled stop, m/s^2 (our choice: firm, well inside the -5 limit).
pub(crate) const STOP_DECEL: f64 = -2.5;
/// The longest the loop keeps commanding a stop without feedback, s (our
/// choice: a stop from 130 km/h at 2.5 m/s^2 takes 14.4 s; past that the DBW
/// node's own command timeout has long taken over).
const STOP_MAX_S: f64 = 15.0;

/// How ticks are paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// A fixed rate against the wall clock: the car.
    RealTime,
    /// Co-simulation: a tick starts when the node's DBW_STATUS frame (the
    /// last of each of its steps) arrives; `timeout` without one counts as a
    /// period with no feedback. Immune to the host's scheduling stalls.
    Lockstep { timeout: Duration },
}

#[derive(Debug, Clone, Serialize)]
pub struct Takeover {
    pub time_s: f64,
    pub reason: String,
    pub matrix: ActionMatrix,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopEnd {
    RouteDone,
    Takeover,
    WatchdogStop,
    /// One message's rolling counter went wrong too often: a controlled stop.
    IntegrityStop,
    EmergencyStop,
    NeverReady,
    MaxTicks,
}

#[derive(Debug, Clone, Serialize)]
pub struct LiveReport {
    pub end: LoopEnd,
    pub ticks: u64,
    /// Tick at which the watchdog fired, when it did.
    pub watchdog_tick: Option<u64>,
    /// Ticks between the last valid feedback and the stop command.
    pub watchdog_periods: Option<u64>,
    /// Stop commands sent after the watchdog fired (ramp at the jerk limit,
    /// then hold until the last known speed would be zero).
    pub stop_commands: u64,
    pub takeovers: Vec<Takeover>,
    pub dropped_frames: BTreeMap<String, u64>,
    pub frames_sent: u64,
    pub frames_received: u64,
    pub period_jitter_p99_ms: f64,
    pub compute_p99_ms: f64,
    /// Every frame of the trip, candump format.
    #[serde(skip)]
    pub candump: Vec<String>,
}

/// What a screen shows of the loop, published every tick (never waited on).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Telemetry {
    pub t: f64,
    pub ticks: u64,
    pub engaged: bool,
    pub speed_mps: f64,
    pub accel_cmd: f64,
    pub steer_rad: f64,
    pub lateral_error_m: f64,
    /// Share of the route behind the car, 0..1.
    pub progress: f64,
    pub frames_received: u64,
    pub frames_sent: u64,
    pub frames_dropped: u64,
    /// Periods since the last valid feedback frame.
    pub feedback_age_periods: u64,
    pub compute_ms: f64,
    pub period_ms: f64,
    pub end: Option<LoopEnd>,
}

/// What the safety driver can ask of a running loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LoopCommand {
    /// Hand the car back to the driver now (recorded as a takeover).
    Disengage,
    /// Brake as hard as the safety limits allow, steering held.
    EmergencyStop,
}

#[derive(Debug, Default, Clone)]
struct Feedback {
    /// The sensors as the frames report them.
    sensed: Readings,
    ready: bool,
    override_reason: Option<String>,
    have_pose: bool,
}

pub struct LiveLoop {
    link: Box<dyn CanTransport>,
    dbc: Dbc,
    rx: RxChecker,
    safety: SafetyLayer,
    ctrl: MotionController,
    envelope: Envelope,
    scenario: Scenario,
    vehicle: VehicleParams,
    matrix: watch::Receiver<ActionMatrix>,
    wall_period: Duration,
    interface: String,
    pacing: Pacing,
    status_id: u32,
    telemetry: Option<watch::Sender<Telemetry>>,
    commands: Option<std::sync::mpsc::Receiver<LoopCommand>>,
    /// What the car believes of the road (from the camera's scene reading);
    /// None: nothing read yet, the planner assumes its configured friction.
    road: Option<RoadEstimate>,
    /// Which lead the planner follows (`sim::Perception`, as in-process).
    planner: PlannerSettings,
}

fn p99(mut xs: Vec<f64>) -> f64 {
    if xs.is_empty() {
        return 0.0;
    }
    xs.sort_by(|a, b| a.total_cmp(b));
    xs[(xs.len() * 99 / 100).min(xs.len() - 1)]
}

impl LiveLoop {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        link: Box<dyn CanTransport>,
        dbc: Dbc,
        safety: SafetyLayer,
        controller: &ControllerConfig,
        envelope: Envelope,
        scenario: Scenario,
        vehicle: VehicleParams,
        matrix: watch::Receiver<ActionMatrix>,
        speedup: f64,
    ) -> LiveLoop {
        let interface = link.describe();
        let status_id = dbc.message("DBW_STATUS").map_or(u32::MAX, |m| m.id);
        LiveLoop {
            pacing: Pacing::RealTime,
            status_id,
            telemetry: None,
            commands: None,
            road: None,
            planner: controller.planner.clone(),
            rx: RxChecker::new(dbc.clone())
                .with_counter_budget(safety.limits().wrong_counter_budget),
            dbc,
            safety,
            ctrl: MotionController::new(controller, &vehicle.chassis()),
            envelope,
            scenario,
            vehicle,
            matrix,
            wall_period: Duration::from_secs_f64(controller.control_period_s / speedup.max(0.01)),
            link,
            interface,
        }
    }

    /// The planner's road inputs, from the scene the co-pilot read.
    pub fn with_road(mut self, road: RoadEstimate) -> LiveLoop {
        self.road = Some(road);
        self
    }

    pub fn with_pacing(mut self, pacing: Pacing) -> LiveLoop {
        self.pacing = pacing;
        self
    }

    /// Publish a `Telemetry` snapshot every tick.
    pub(crate) fn with_telemetry(mut self, tx: watch::Sender<Telemetry>) -> LiveLoop {
        self.telemetry = Some(tx);
        self
    }

    /// Take safety-driver commands between ticks.
    pub(crate) fn with_commands(mut self, rx: std::sync::mpsc::Receiver<LoopCommand>) -> LiveLoop {
        self.commands = Some(rx);
        self
    }

    fn publish(&self, t: Telemetry) {
        if let Some(tx) = &self.telemetry {
            tx.send_replace(t);
        }
    }

    fn absorb(&mut self, f: &CanFrame, fb: &mut Feedback) -> bool {
        let FrameCheck::Accepted(v) = self.rx.check(f) else {
            return false;
        };
        let name = self
            .dbc
            .message_by_id(f.id)
            .map(|m| m.name.clone())
            .unwrap_or_default();
        let get = |k: &str| v.get(k).copied().unwrap_or(0.0);
        match name.as_str() {
            "VEHICLE_SPEED" => fb.sensed.speed_mps = get("VEHICLE_SPEED"),
            "STEER_FEEDBACK" => {
                fb.sensed.steer_rad = get("STEER_ANGLE");
                if get("DRIVER_TORQUE").abs() > self.safety.limits().driver_torque_override_nm {
                    fb.override_reason = Some("driver steering torque".into());
                }
            }
            "DBW_STATUS" => {
                fb.ready = get("DBW_READY") > 0.5;
                for (sig, why) in [
                    ("OVERRIDE_BRAKE", "driver brake pedal"),
                    ("OVERRIDE_ACCEL", "driver accelerator pedal"),
                    ("OVERRIDE_STEER", "driver steering"),
                ] {
                    if get(sig) > 0.5 {
                        fb.override_reason = Some(why.into());
                    }
                }
            }
            "INS_POSITION" => {
                fb.sensed.x = get("POS_X");
                fb.sensed.y = get("POS_Y");
                fb.have_pose = true;
            }
            "INS_MOTION" => {
                fb.sensed.heading = get("HEADING");
                fb.sensed.course_slip = get("COURSE_SLIP");
            }
            "RADAR_LEAD" => {
                fb.sensed.lead =
                    (get("LEAD_VALID") > 0.5).then(|| (get("LEAD_GAP"), get("LEAD_SPEED")))
            }
            _ => {}
        }
        true
    }

    fn send(&mut self, frames: &[CanFrame], t: f64, report: &mut LiveReport) {
        for f in frames {
            if let Err(e) = self.link.send(f) {
                tracing::warn!("send failed: {e}");
            }
            report.frames_sent += 1;
            report.candump.push(format_line(t, &self.interface, f));
        }
    }

    /// Without feedback: ramp the acceleration down to `STOP_DECEL` at the
    /// safety layer's rate limit, steering held, and keep commanding it until
    /// the last known speed would have reached zero. Nothing is read: there
    /// is nobody to listen to.
    fn controlled_stop(
        &mut self,
        decel: f64,
        speed: f64,
        steer: f64,
        t0: f64,
        report: &mut LiveReport,
    ) {
        let dt = self.ctrl.period_s();
        let rate = self.safety.limits().accel_rate_max.max(1e-3);
        let ramp_s = (self.safety.last_accel() - decel).max(0.0) / rate;
        let stop_s = (ramp_s + speed.max(0.0) / -decel).min(STOP_MAX_S);
        let ticks = (stop_s / dt).ceil() as u64 + 1;
        let start = Instant::now();
        for i in 0..ticks {
            if self.pacing == Pacing::RealTime {
                let due = start + self.wall_period.mul_f64(i as f64);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
            }
            // The speed last known: the stop only slows the car, so the
            // steering limits of that speed are the tightest it meets.
            match self.safety.commands(decel, steer, speed, dt, true) {
                Ok(frames) => self.send(&frames, t0 + i as f64 * dt, report),
                Err(e) => {
                    tracing::warn!("stop command refused: {e}");
                    break;
                }
            }
            report.stop_commands += 1;
        }
    }

    /// Drives until the route is done, a takeover, a watchdog stop or
    /// `max_ticks`. Each tick: receive, then (not engaged) engage, or
    /// (engaged) check what ends the trip and run one control step.
    pub fn run(&mut self, max_ticks: u64) -> LiveReport {
        let mut report = LiveReport {
            end: LoopEnd::MaxTicks,
            ticks: 0,
            watchdog_tick: None,
            watchdog_periods: None,
            stop_commands: 0,
            takeovers: vec![],
            dropped_frames: BTreeMap::new(),
            frames_sent: 0,
            frames_received: 0,
            period_jitter_p99_ms: 0.0,
            compute_p99_ms: 0.0,
            candump: vec![],
        };
        let mut tick = Ticking {
            fb: Feedback::default(),
            last_valid: None,
            hint: (0, 0),
            jitter: vec![],
            compute: vec![],
            start: Instant::now(),
            last_tick_at: None,
            last_period_ms: 0.0,
        };
        let ready_ticks = (self.safety.limits().ready_wait_s / self.ctrl.period_s()).ceil() as u64;
        for k in 0..max_ticks {
            report.ticks = k + 1;
            self.receive(k, &mut tick, &mut report);
            let t = k as f64 * self.ctrl.period_s();
            let end = if !self.safety.engaged() {
                self.engage(k, t, ready_ticks, &tick.fb, &mut report)
            } else {
                self.trip_ends(k, t, &mut tick, &mut report)
                    .or_else(|| self.control(k, t, &mut tick, &mut report))
            };
            if let Some(end) = end {
                report.end = end;
                break;
            }
        }
        self.finish(tick, &mut report);
        report
    }

    /// Collects frames until this tick's deadline (real time) or the node's
    /// end-of-step frame (lock-step); times the period.
    fn receive(&mut self, k: u64, tick: &mut Ticking, report: &mut LiveReport) {
        let dt = self.ctrl.period_s();
        let tick_begin = Instant::now();
        let deadline = match self.pacing {
            Pacing::RealTime => tick.start + self.wall_period.mul_f64(k as f64),
            Pacing::Lockstep { timeout } => tick_begin + timeout,
        };
        loop {
            let wait = deadline.saturating_duration_since(Instant::now());
            match self.link.recv(wait.max(Duration::from_micros(50))) {
                Ok(Some(f)) => {
                    report.frames_received += 1;
                    report
                        .candump
                        .push(format_line(k as f64 * dt, &self.interface, &f));
                    if self.absorb(&f, &mut tick.fb) {
                        tick.last_valid = Some(k);
                        if matches!(self.pacing, Pacing::Lockstep { .. }) && f.id == self.status_id
                        {
                            break;
                        }
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!("receive failed: {e}");
                    std::thread::sleep(wait);
                }
            }
            if Instant::now() >= deadline {
                break;
            }
        }
        let now = Instant::now();
        // Period jitter means something only against the wall clock.
        if let (Some(prev), Pacing::RealTime) = (tick.last_tick_at, self.pacing) {
            tick.jitter
                .push(((now - prev).as_secs_f64() - self.wall_period.as_secs_f64()).abs() * 1e3);
        }
        tick.last_period_ms = tick
            .last_tick_at
            .map_or(0.0, |p| (now - p).as_secs_f64() * 1e3);
        tick.last_tick_at = Some(now);
    }

    /// Not engaged: heartbeat, and engage once the vehicle is ready and
    /// located; gives up after the ready wait.
    fn engage(
        &mut self,
        k: u64,
        t: f64,
        ready_ticks: u64,
        fb: &Feedback,
        report: &mut LiveReport,
    ) -> Option<LoopEnd> {
        if let Ok(f) = self.safety.heartbeat() {
            self.send(&[f], t, report);
        }
        self.safety.on_status(fb.ready, fb.sensed.steer_rad);
        if fb.ready && fb.have_pose {
            match self.safety.engage() {
                Ok(f) => {
                    self.ctrl.reset(0.0, fb.sensed.steer_rad);
                    self.send(&[f], t, report);
                }
                Err(e) => tracing::warn!("engage refused: {e}"),
            }
            None
        } else {
            (k > ready_ticks).then_some(LoopEnd::NeverReady)
        }
    }

    /// What ends an engaged trip before its control step: a driver override,
    /// the safety driver's command, the watchdog.
    fn trip_ends(
        &mut self,
        k: u64,
        t: f64,
        tick: &mut Ticking,
        report: &mut LiveReport,
    ) -> Option<LoopEnd> {
        let matrix = *self.matrix.borrow();
        let fb = &mut tick.fb;
        // Driver override: disengage within this tick and record the takeover.
        let reason = match fb.override_reason.take() {
            Some(reason) => Some(reason),
            None => match self.commands.as_ref().and_then(|c| c.try_recv().ok()) {
                Some(LoopCommand::Disengage) => Some("safety driver disengaged".to_string()),
                Some(LoopCommand::EmergencyStop) => {
                    let hardest = self.safety.limits().accel_min;
                    self.controlled_stop(
                        hardest,
                        fb.sensed.speed_mps,
                        fb.sensed.steer_rad,
                        t,
                        report,
                    );
                    return Some(LoopEnd::EmergencyStop);
                }
                None => None,
            },
        };
        if let Some(reason) = reason {
            if let Ok(f) = self.safety.disengage() {
                self.send(&[f], t, report);
            }
            report.takeovers.push(Takeover {
                time_s: t,
                reason,
                matrix,
            });
            return Some(LoopEnd::Takeover);
        }
        // Watchdog: no valid feedback for 3 periods -> controlled stop.
        let silent = tick.last_valid.map_or(k, |l| k - l);
        if silent >= WATCHDOG_PERIODS {
            report.watchdog_tick = Some(k);
            report.watchdog_periods = Some(silent);
            self.controlled_stop(
                STOP_DECEL,
                fb.sensed.speed_mps,
                fb.sensed.steer_rad,
                t,
                report,
            );
            return Some(LoopEnd::WatchdogStop);
        }
        if let Some(id) = self.rx.counter_budget_spent() {
            tracing::warn!("message {id:#x}: too many wrong counters; controlled stop");
            self.controlled_stop(
                STOP_DECEL,
                fb.sensed.speed_mps,
                fb.sensed.steer_rad,
                t,
                report,
            );
            return Some(LoopEnd::IntegrityStop);
        }
        None
    }

    /// One control step: where we are, what the planner and controllers
    /// command, through the safety layer onto the link; telemetry out.
    fn control(
        &mut self,
        k: u64,
        t: f64,
        tick: &mut Ticking,
        report: &mut LiveReport,
    ) -> Option<LoopEnd> {
        let tick_started = Instant::now();
        let matrix = *self.matrix.borrow();
        let perception = Perception {
            scenario: &self.scenario,
            vehicle: &self.vehicle,
            planner: &self.planner,
            road: self.road,
        };
        let Perceived {
            observation: obs,
            on_reference: on_ref,
            on_road,
        } = perception.observe(&tick.fb.sensed, &self.ctrl, &mut tick.hint);
        let road_end = self.scenario.road.length();
        if on_road.s >= road_end - ROUTE_END_MARGIN_M {
            return Some(LoopEnd::RouteDone);
        }
        let cmd = self.ctrl.step(&obs, &matrix);
        let envelope_ok = self.envelope.contains(&matrix);
        let speed = tick.fb.sensed.speed_mps;
        match self.safety.commands(
            cmd.accel,
            cmd.steer,
            speed,
            self.ctrl.period_s(),
            envelope_ok,
        ) {
            Ok(frames) => self.send(&frames, t, report),
            Err(e) => tracing::warn!("commands refused: {e}"),
        }
        let compute_ms = tick_started.elapsed().as_secs_f64() * 1e3;
        tick.compute.push(compute_ms);
        let fb = &tick.fb;
        self.publish(Telemetry {
            t,
            ticks: k + 1,
            engaged: self.safety.engaged(),
            speed_mps: fb.sensed.speed_mps,
            accel_cmd: cmd.accel,
            steer_rad: fb.sensed.steer_rad,
            lateral_error_m: on_ref.e_y,
            progress: (on_road.s / road_end).clamp(0.0, 1.0),
            frames_received: report.frames_received,
            frames_sent: report.frames_sent,
            frames_dropped: self.rx.faults.values().sum(),
            feedback_age_periods: k - tick.last_valid.unwrap_or(0),
            compute_ms,
            period_ms: tick.last_period_ms,
            end: None,
        });
        None
    }

    /// The trip's totals into the report, and the end onto the telemetry.
    fn finish(&mut self, tick: Ticking, report: &mut LiveReport) {
        report.dropped_frames = self
            .rx
            .faults
            .iter()
            .map(|(k, v)| (format!("{k:?}"), *v))
            .collect();
        report.period_jitter_p99_ms = p99(tick.jitter);
        report.compute_p99_ms = p99(tick.compute);
        if let Some(tx) = &self.telemetry {
            tx.send_modify(|t| {
                t.end = Some(report.end);
                t.engaged = false;
                t.frames_dropped = report.dropped_frames.values().sum();
            });
        }
    }
}

/// What one trip's ticks carry from one to the next.
struct Ticking {
    fb: Feedback,
    last_valid: Option<u64>,
    /// Where the last projection onto the road landed (the next starts there).
    hint: (usize, usize),
    jitter: Vec<f64>,
    compute: Vec<f64>,
    start: Instant,
    last_tick_at: Option<Instant>,
    last_period_ms: f64,
}
