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
use super::{Authority, Jitter, RealtimeStatus, Yields};
use crate::can::transport::CanTransport;
use crate::can::{CanFrame, Dbc, FrameCheck, RxChecker, format_line};
use crate::control::{ControllerConfig, MotionController, PlannerSettings, RoadEstimate};
use crate::domain::ActionMatrix;
use crate::policy::Envelope;
use crate::sim::{Perceived, Perception, ROUTE_END_MARGIN_M, Readings, Scenario, VehicleParams};

/// Feedback periods without a valid frame before the controlled stop.
pub(crate) const WATCHDOG_PERIODS: u64 = 3;
/// Our node's name in the DBC: the messages it transmits are the commands.
const OUR_NODE: &str = "DRIVETUNE";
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

/// Whose input it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TakeoverKind {
    Brake,
    Accelerator,
    Steering,
    /// The safety driver's disengage on the screen.
    SafetyDriver,
}

#[derive(Debug, Clone, Serialize)]
pub struct Takeover {
    /// Into the trip: since the vehicle confirmed the engagement, s (the
    /// car's time; the engage handshake's length depends on the host).
    pub time_s: f64,
    pub kind: TakeoverKind,
    /// What it took back: everything (the trip ended) or the pedals only.
    pub yields: Yields,
    pub reason: String,
    pub matrix: ActionMatrix,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopEnd {
    RouteDone,
    Takeover,
    WatchdogStop,
    /// One message's rolling counter went wrong too often, a message was
    /// lost, or the speed sources disagreed: a controlled stop.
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
    /// Why an integrity stop was made, in words.
    pub stop_reason: Option<String>,
    /// Messages that went without a valid frame past their timeout.
    pub lost_messages: Vec<String>,
    /// Control periods in which the speed sources disagreed.
    pub speed_disagreement_periods: u64,
    /// Real time: periods skipped because the loop ran late past one.
    pub missed_periods: u64,
    /// Lock-step: ticks in which the node's step did not come in time.
    pub lockstep_timeouts: u64,
    /// The tick the trip began (the vehicle confirmed the engagement):
    /// `ticks` less this is the trip's length in periods, without the
    /// handshake, whose length depends on the host.
    pub trip_began_tick: Option<u64>,
    pub dropped_frames: BTreeMap<String, u64>,
    pub frames_sent: u64,
    pub frames_received: u64,
    pub period_jitter_p99_ms: f64,
    /// The period's error against the wall clock (real-time pacing only).
    pub jitter: Jitter,
    pub compute_p99_ms: f64,
    /// What the real-time mode got, when it was asked for.
    pub realtime: Option<RealtimeStatus>,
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
    /// The driver has the pedals (accelerator pressed); we steer.
    pub driver_has_pedals: bool,
    /// The engage transition's tighter limits hold.
    pub transition: bool,
    /// Wrong rolling counters so far (all messages).
    pub wrong_counters: u64,
    /// The longest any message the loop reads has gone without a valid frame, s.
    pub oldest_message_s: f64,
    /// Control periods in a row in which the speed sources disagree.
    pub speed_disagreement_run: u32,
    /// Periods skipped so far because the loop ran late (real time), or
    /// ticks without the node's step (lock-step).
    pub late_periods: u64,
    pub compute_ms: f64,
    pub period_ms: f64,
    /// The real-time mode, when it was asked for: whether the loop's thread
    /// got its priority, and whether memory is locked.
    pub realtime: Option<(bool, bool)>,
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
    /// The driver's inputs as the last DBW_STATUS and STEER_FEEDBACK say.
    brake_pressed: bool,
    accel_pressed: bool,
    steer_flag: bool,
    steer_torque: bool,
    /// The node says it is engaged (DBW_STATUS's ENGAGED).
    node_engaged: bool,
    /// Mean of the four wheel speeds, m/s.
    wheel_speed_mps: Option<f64>,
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
    /// The messages the loop reads, each with its timeout.
    watched: Vec<Watched>,
    realtime: bool,
}

/// A message the loop reads and how long it may go unheard.
#[derive(Debug, Clone)]
struct Watched {
    id: u32,
    name: String,
    timeout_ticks: u64,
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
        let steering = safety.limits().steering(&vehicle.chassis());
        let status_id = dbc.message("DBW_STATUS").map_or(u32::MAX, |m| m.id);
        let period = controller.control_period_s;
        // Every periodic message the DBW node sends: what we do not send
        // ourselves and the DBC gives a period.
        let watched = dbc
            .messages()
            .iter()
            .filter(|m| m.transmitter.as_deref() != Some(OUR_NODE))
            .filter_map(|m| {
                let cycle_s = m.cycle_time_ms? as f64 / 1000.0;
                let timeout_s = safety.limits().message_timeout_s(cycle_s);
                Some(Watched {
                    id: m.id,
                    name: m.name.clone(),
                    timeout_ticks: ((timeout_s / period).ceil() as u64).max(1),
                })
            })
            .collect();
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
            // The MPC plans within the layer's speed-dependent bounds, so
            // that what it plans is what the layer lets through (the
            // in-process trip does the same: sim::TripSetup::steering).
            ctrl: MotionController::new(controller, &vehicle.chassis())
                .with_steering_limits(steering),
            watched,
            realtime: false,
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

    /// Run the loop's thread in the real-time mode (`[realtime]` in
    /// assets/vehicle/safety.toml) as far as the system allows.
    pub fn with_realtime(mut self, on: bool) -> LiveLoop {
        self.realtime = on;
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
            "WHEEL_SPEEDS" => {
                let wheels = [
                    "WHEEL_SPEED_FL",
                    "WHEEL_SPEED_FR",
                    "WHEEL_SPEED_RL",
                    "WHEEL_SPEED_RR",
                ];
                fb.wheel_speed_mps = Some(wheels.iter().map(|w| get(w)).sum::<f64>() / 4.0);
            }
            "STEER_FEEDBACK" => {
                fb.sensed.steer_rad = get("STEER_ANGLE");
                fb.steer_torque =
                    get("DRIVER_TORQUE").abs() > self.safety.limits().driver_torque_override_nm;
            }
            "DBW_STATUS" => {
                fb.ready = get("DBW_READY") > 0.5;
                fb.node_engaged = get("ENGAGED") > 0.5;
                fb.brake_pressed = get("OVERRIDE_BRAKE") > 0.5;
                fb.accel_pressed = get("OVERRIDE_ACCEL") > 0.5;
                fb.steer_flag = get("OVERRIDE_STEER") > 0.5;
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

    /// A controlled stop from the speed and steering last sensed.
    fn stop_from(&mut self, tick: &Ticking, decel: f64, t: f64, report: &mut LiveReport) {
        let (speed, steer) = (tick.fb.sensed.speed_mps, tick.fb.sensed.steer_rad);
        self.controlled_stop(decel, speed, steer, t, report);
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
            match self.safety.stop_commands(decel, steer, speed, dt) {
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
            stop_reason: None,
            lost_messages: vec![],
            speed_disagreement_periods: 0,
            missed_periods: 0,
            lockstep_timeouts: 0,
            trip_began_tick: None,
            dropped_frames: BTreeMap::new(),
            frames_sent: 0,
            frames_received: 0,
            period_jitter_p99_ms: 0.0,
            jitter: Jitter::default(),
            compute_p99_ms: 0.0,
            realtime: None,
            candump: vec![],
        };
        if self.realtime {
            // On this thread: the loop runs here.
            report.realtime = Some(super::enter_realtime(self.safety.limits().realtime));
        }
        let mut tick = Ticking {
            fb: Feedback::default(),
            last_valid: None,
            hint: (0, 0),
            jitter: vec![],
            compute: vec![],
            start: Instant::now(),
            last_tick_at: None,
            last_period_ms: 0.0,
            seen: BTreeMap::new(),
            engaged_at: None,
            brake_before: false,
            driver_pedals: false,
            speed_run: 0,
            last_control: None,
            oldest_message_s: 0.0,
            trip_began: None,
        };
        let ready_ticks = (self.safety.limits().ready_wait_s / self.ctrl.period_s()).ceil() as u64;
        let mut k = 0;
        while k < max_ticks {
            report.ticks = k + 1;
            let stepped = self.receive(k, &mut tick, &mut report);
            let t = k as f64 * self.ctrl.period_s();
            let end = if !self.safety.engaged() {
                self.engage(k, t, ready_ticks, &mut tick, &mut report)
            } else {
                // In lock-step a tick without the node's step sends nothing:
                // a second command set would queue behind the first and put
                // every later command a period late (it counts as silent).
                // In real time the node's own clock runs: a command before
                // its confirmation is only ignored, not answered late.
                if tick.fb.node_engaged || self.pacing == Pacing::RealTime {
                    tick.trip_began.get_or_insert(k);
                }
                self.trip_ends(k, t, &mut tick, &mut report).or_else(|| {
                    if !stepped {
                        report.lockstep_timeouts += 1;
                        None
                    } else if tick.trip_began.is_some() {
                        self.control(k, t, &mut tick, &mut report)
                    } else {
                        // The node refuses (a driver input at engagement)
                        // or never reads the request.
                        let since = k - tick.engaged_at.unwrap_or(k);
                        (since > ready_ticks).then(|| {
                            tracing::warn!("the vehicle never confirmed the engagement");
                            LoopEnd::NeverReady
                        })
                    }
                })
            };
            if let Some(end) = end {
                report.end = end;
                break;
            }
            k += 1;
            // Real time, late by more than a period (the host stalled the
            // loop): the missed periods are skipped, not caught up, so that
            // no burst of commands goes out at once; the next command's
            // rate limits count the whole time since the last one.
            if self.pacing == Pacing::RealTime {
                let due = (tick.start.elapsed().as_secs_f64() / self.wall_period.as_secs_f64())
                    .floor() as u64;
                if due > k {
                    report.missed_periods += due - k;
                    k = due;
                }
            }
        }
        self.finish(tick, &mut report);
        report
    }

    /// Collects frames until this tick's deadline (real time) or the node's
    /// end-of-step frame (lock-step); times the period.
    /// Returns whether this tick has the node's step (always, in real time).
    fn receive(&mut self, k: u64, tick: &mut Ticking, report: &mut LiveReport) -> bool {
        let mut stepped = self.pacing == Pacing::RealTime;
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
                        tick.seen.insert(f.id, k);
                    }
                    // The node's step is over when its DBW_STATUS comes,
                    // valid or not (a bad one is counted, not waited out).
                    if matches!(self.pacing, Pacing::Lockstep { .. }) && f.id == self.status_id {
                        stepped = true;
                        break;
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
        stepped
    }

    /// Not engaged: heartbeat, and engage once the vehicle is ready and
    /// located; gives up after the ready wait.
    fn engage(
        &mut self,
        k: u64,
        t: f64,
        ready_ticks: u64,
        tick: &mut Ticking,
        report: &mut LiveReport,
    ) -> Option<LoopEnd> {
        let fb = &tick.fb;
        if let Ok(f) = self.safety.heartbeat() {
            self.send(&[f], t, report);
        }
        self.safety.on_status(fb.ready, fb.sensed.steer_rad);
        if fb.ready && fb.have_pose {
            match self.safety.engage() {
                Ok(f) => {
                    self.ctrl.reset(0.0, fb.sensed.steer_rad);
                    tick.engaged_at = Some(k);
                    tick.brake_before = fb.brake_pressed;
                    self.send(&[f], t, report);
                }
                Err(e) => tracing::warn!("engage refused: {e}"),
            }
            None
        } else {
            (k > ready_ticks).then_some(LoopEnd::NeverReady)
        }
    }

    /// What ends an engaged trip before its control step: a driver override
    /// that takes everything, the safety driver's command, the watchdog, an
    /// integrity fault. An accelerator press is recorded and leaves the
    /// steering ours (`Ticking::driver_pedals`).
    fn trip_ends(
        &mut self,
        k: u64,
        t: f64,
        tick: &mut Ticking,
        report: &mut LiveReport,
    ) -> Option<LoopEnd> {
        let matrix = *self.matrix.borrow();
        let rules = self.safety.limits().overrides;
        let trip_t = tick
            .trip_began
            .map_or(0.0, |b| k.saturating_sub(b) as f64 * self.ctrl.period_s());
        let fb = &tick.fb;
        // The driver's inputs, each with what it takes back. The brake
        // counts on its rising edge (a pedal already down at engagement is
        // the node's to refuse); the wheel and the accelerator while held.
        let brake_edge = fb.brake_pressed && !tick.brake_before;
        tick.brake_before = fb.brake_pressed;
        let mut inputs = vec![];
        if brake_edge {
            inputs.push((TakeoverKind::Brake, rules.brake, "driver brake pedal"));
        }
        if fb.steer_flag || fb.steer_torque {
            let why = if fb.steer_flag {
                "driver steering"
            } else {
                "driver steering torque"
            };
            inputs.push((TakeoverKind::Steering, rules.steering, why));
        }
        if fb.accel_pressed {
            inputs.push((
                TakeoverKind::Accelerator,
                rules.accelerator,
                "driver accelerator pedal",
            ));
        }
        let mut pedals = false;
        for (kind, yields, why) in inputs {
            match yields {
                Yields::All => {
                    return Some(self.take_over((t, trip_t), kind, why, matrix, report));
                }
                Yields::Longitudinal => {
                    pedals = true;
                    if !tick.driver_pedals {
                        report.takeovers.push(Takeover {
                            time_s: trip_t,
                            kind,
                            yields,
                            reason: format!("{why}: the driver has the pedals, we steer"),
                            matrix,
                        });
                    }
                }
            }
        }
        if tick.driver_pedals && !pedals {
            // The pedal let go: the speed controller starts again from
            // what the car does now.
            self.ctrl.resume_longitudinal(0.0);
        }
        tick.driver_pedals = pedals;
        match self.commands.as_ref().and_then(|c| c.try_recv().ok()) {
            Some(LoopCommand::Disengage) => {
                return Some(self.take_over(
                    (t, trip_t),
                    TakeoverKind::SafetyDriver,
                    "safety driver disengaged",
                    matrix,
                    report,
                ));
            }
            Some(LoopCommand::EmergencyStop) => {
                let hardest = self.safety.limits().accel_min;
                self.stop_from(tick, hardest, t, report);
                return Some(LoopEnd::EmergencyStop);
            }
            None => {}
        }
        // Watchdog: no valid feedback for 3 periods -> controlled stop.
        let silent = tick.last_valid.map_or(k, |l| k - l);
        if silent >= WATCHDOG_PERIODS {
            report.watchdog_tick = Some(k);
            report.watchdog_periods = Some(silent);
            self.stop_from(tick, STOP_DECEL, t, report);
            return Some(LoopEnd::WatchdogStop);
        }
        let fault = self.integrity_fault(k, tick, report)?;
        tracing::warn!("{fault}; controlled stop");
        report.stop_reason = Some(fault);
        self.stop_from(tick, STOP_DECEL, t, report);
        Some(LoopEnd::IntegrityStop)
    }

    /// Disengages, records the takeover; the trip ends. `(t, trip_t)`: the
    /// loop's clock and the time into the trip.
    fn take_over(
        &mut self,
        (t, trip_t): (f64, f64),
        kind: TakeoverKind,
        why: &str,
        matrix: ActionMatrix,
        report: &mut LiveReport,
    ) -> LoopEnd {
        if let Ok(f) = self.safety.disengage() {
            self.send(&[f], t, report);
        }
        report.takeovers.push(Takeover {
            time_s: trip_t,
            kind,
            yields: Yields::All,
            reason: why.to_string(),
            matrix,
        });
        LoopEnd::Takeover
    }

    /// The integrity rules past the watchdog, the first broken in words:
    /// one message's wrong counters over the budget, one message lost past
    /// its timeout, the speed sources disagreeing.
    fn integrity_fault(
        &self,
        k: u64,
        tick: &mut Ticking,
        report: &mut LiveReport,
    ) -> Option<String> {
        let name_of = |id: u32| {
            self.dbc
                .message_by_id(id)
                .map_or(format!("{id:#x}"), |m| m.name.clone())
        };
        if let Some(id) = self.rx.counter_budget_spent() {
            return Some(format!(
                "{}: {} wrong rolling counters",
                name_of(id),
                self.safety.limits().wrong_counter_budget
            ));
        }
        let since = tick.engaged_at.unwrap_or(k);
        let dt = self.ctrl.period_s();
        let mut oldest = 0.0f64;
        for w in &self.watched {
            let last = tick.seen.get(&w.id).copied().unwrap_or(since).max(since);
            let silent = k.saturating_sub(last);
            oldest = oldest.max(silent as f64 * dt);
            if silent >= w.timeout_ticks {
                report.lost_messages.push(w.name.clone());
                return Some(format!(
                    "{}: no valid frame for {:.2} s (timeout {:.2} s)",
                    w.name,
                    silent as f64 * dt,
                    w.timeout_ticks as f64 * dt
                ));
            }
        }
        tick.oldest_message_s = oldest;
        let l = self.safety.limits();
        if let Some(wheels) = tick.fb.wheel_speed_mps {
            let v = tick.fb.sensed.speed_mps;
            let allowed = l
                .speed_disagreement_mps
                .max(l.speed_disagreement_ratio * wheels.abs());
            if (v - wheels).abs() > allowed {
                tick.speed_run += 1;
                report.speed_disagreement_periods += 1;
            } else {
                tick.speed_run = 0;
            }
            if tick.speed_run >= l.speed_disagreement_periods {
                return Some(format!(
                    "vehicle speed {v:.2} m/s and the wheels' {wheels:.2} m/s disagree for {} periods",
                    tick.speed_run
                ));
            }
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
        let authority = if tick.driver_pedals {
            Authority::LateralOnly
        } else {
            Authority::Full
        };
        // The time since the last command set: one period, or more after
        // skipped ones (the rate limits are per second of the car's time).
        let periods = tick
            .last_control
            .map_or(1, |last| k.saturating_sub(last).max(1));
        tick.last_control = Some(k);
        match self.safety.commands(
            cmd.accel,
            cmd.steer,
            speed,
            self.ctrl.period_s() * periods as f64,
            envelope_ok,
            authority,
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
            driver_has_pedals: tick.driver_pedals,
            transition: self.safety.in_transition(),
            wrong_counters: self
                .rx
                .faults
                .get(&crate::can::FrameFault::StaleCounter)
                .copied()
                .unwrap_or(0),
            oldest_message_s: tick.oldest_message_s,
            speed_disagreement_run: tick.speed_run,
            late_periods: report.missed_periods + report.lockstep_timeouts,
            compute_ms,
            period_ms: tick.last_period_ms,
            realtime: report
                .realtime
                .as_ref()
                .map(|r| (r.priority.is_ok(), r.memory_locked.is_ok())),
            end: None,
        });
        None
    }

    /// The trip's totals into the report, and the end onto the telemetry.
    fn finish(&mut self, tick: Ticking, report: &mut LiveReport) {
        report.trip_began_tick = tick.trip_began;
        report.dropped_frames = self
            .rx
            .faults
            .iter()
            .map(|(k, v)| (format!("{k:?}"), *v))
            .collect();
        report.jitter = Jitter::of(&tick.jitter, self.wall_period.as_secs_f64() * 1e3);
        report.period_jitter_p99_ms = report.jitter.p99_ms;
        report.compute_p99_ms = crate::domain::percentile(&tick.compute, 0.99).unwrap_or(0.0);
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
    /// Per message ID, the tick of its last valid frame.
    seen: BTreeMap<u32, u64>,
    engaged_at: Option<u64>,
    /// The brake pedal as the last tick saw it (overrides on its rising edge).
    brake_before: bool,
    /// The driver holds the accelerator: we steer, they have the pedals.
    driver_pedals: bool,
    /// Periods in a row with the speed sources disagreeing.
    speed_run: u32,
    /// The tick of the last command set sent.
    last_control: Option<u64>,
    oldest_message_s: f64,
    /// The tick the trip began: the vehicle confirmed the engagement (in
    /// real time, the first engaged tick). Until then, in lock-step, a
    /// status is one the node sent before it read the request (it drove
    /// no period for it), so no command answers it: a command per such
    /// status would leave every later command a period or more behind.
    trip_began: Option<u64>,
}
