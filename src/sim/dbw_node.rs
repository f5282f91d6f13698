//! The simulator as a drive-by-wire CAN node: it consumes command frames and
//! publishes the feedback a real car (and its INS and radar) would, so the
//! live loop is the same code whichever is on the other end.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::world::{ROUTE_END_MARGIN_M, Readings, World};
use super::{Actuators, Sample, Scenario, TripEnd, TripLog, VehicleParams, VehicleState};
use super::{Weather, WeatherEffects};
use crate::can::transport::CanTransport;
use crate::can::{CanFrame, Dbc, DbcError, FrameCheck, RxChecker, encode_counted};
use crate::domain::ActionMatrix;

/// Which control the driver takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverrideKind {
    Brake,
    Accel,
    Steer,
}

impl std::str::FromStr for OverrideKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "brake" => Ok(OverrideKind::Brake),
            "accel" | "accelerator" => Ok(OverrideKind::Accel),
            "steer" | "steering" => Ok(OverrideKind::Steer),
            other => Err(format!(
                "unknown override '{other}' (brake, accel or steer)"
            )),
        }
    }
}

/// What can be asked of a running node from outside (a keyboard, a test, a
/// simulated passenger): the driver takes a control, or lets go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeCommand {
    Override(OverrideKind),
    Release,
}

impl std::str::FromStr for NodeCommand {
    type Err = String;
    /// `override brake|accel|steer` or `release`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut words = s.split_whitespace();
        match (words.next(), words.next(), words.next()) {
            (Some("release"), None, None) => Ok(NodeCommand::Release),
            (Some("override"), Some(kind), None) => Ok(NodeCommand::Override(kind.parse()?)),
            _ => Err(format!(
                "unknown command '{}' (override brake|accel|steer, or release)",
                s.trim()
            )),
        }
    }
}

/// Someone in the car watching each step (a simulated passenger): sees the
/// ground truth of the step and may take a control, as a driver would.
pub(crate) type Observer = Box<dyn FnMut(&Sample) -> Option<NodeCommand> + Send>;

/// How `run_lockstep` runs the node.
#[derive(Default)]
pub struct NodeRunOptions {
    /// Go silent (keep driving, send nothing) from this scenario time, s.
    pub silent_after: Option<f64>,
    /// Never step faster than the wall clock (a stand-in for a real car's
    /// timing; lock-step alone runs as fast as both ends can).
    pub real_time: bool,
    /// Commands taken between steps.
    pub commands: Option<mpsc::Receiver<NodeCommand>>,
    /// Called after every step that advanced time; what it returns is done
    /// before the next step, like a command from `commands`.
    pub observer: Option<Observer>,
}

pub struct SimVehicleNode {
    dbc: Dbc,
    world: World,
    rx: RxChecker,
    engaged: bool,
    accel: f64,
    brake: f64,
    /// Whether the last pedal commands were enabled (the controller leaves
    /// them disabled while the driver holds the accelerator).
    pedals_enabled: bool,
    steer: f64,
    counter: u8,
    override_at: Option<f64>,
    /// The control the driver has taken right now, if any.
    pressed: Option<OverrideKind>,
    /// Send one frame of every fault kind with each step (the loop must drop them).
    inject_faults: bool,
    /// From this scenario time the rolling counter stops moving (a stuck sender).
    frozen_counters_at: Option<f64>,
    /// From this scenario time VEHICLE_SPEED reports this much more than the
    /// car does (a miscalibrated or failing speed sensor), (t, m/s).
    speed_bias_from: Option<(f64, f64)>,
    /// From this scenario time one message is no longer sent, (t, name).
    silenced_from: Option<(f64, String)>,
    /// Scenario time at which the driver first took a control, s.
    pub override_began: Option<f64>,
    /// Road arc length of the rear axle, m.
    pub s: f64,
    /// Ground-truth lateral error of the rear axle from the reference path, m.
    pub max_lateral_error: f64,
    /// Ground truth per step, for the same metrics as `eval drive`.
    pub samples: Vec<Sample>,
    /// What the sensors read at the current instant: a step that runs no
    /// time reports these again, so the noise the trip sees does not depend
    /// on how many such steps the engage handshake took.
    readings_now: Option<Readings>,
}

impl SimVehicleNode {
    pub fn new(
        dbc: Dbc,
        scenario: Scenario,
        effects: WeatherEffects,
        params: VehicleParams,
        seed: u64,
    ) -> SimVehicleNode {
        SimVehicleNode {
            rx: RxChecker::new(dbc.clone()),
            dbc,
            world: World::new(scenario, params, effects, seed),
            engaged: false,
            accel: 0.0,
            brake: 0.0,
            pedals_enabled: true,
            steer: 0.0,
            counter: 0,
            override_at: None,
            pressed: None,
            inject_faults: false,
            frozen_counters_at: None,
            speed_bias_from: None,
            silenced_from: None,
            override_began: None,
            s: 0.0,
            max_lateral_error: 0.0,
            samples: Vec::new(),
            readings_now: None,
        }
    }

    /// The trip so far as a log the evaluation's metric functions read.
    pub fn trip_log(&self, matrix: ActionMatrix, weather: Weather) -> TripLog {
        let scenario = self.world.scenario();
        let end = if self.s >= scenario.road.length() - ROUTE_END_MARGIN_M {
            TripEnd::Completed
        } else {
            TripEnd::Timeout
        };
        TripLog {
            scenario: scenario.kind,
            weather,
            matrix,
            period_s: self
                .samples
                .windows(2)
                .next()
                .map_or(0.02, |w| w[1].t - w[0].t),
            samples: self.samples.clone(),
            end,
            mpc_failures: 0,
            mpc_solve_time_max: Duration::ZERO,
        }
    }

    /// The driver presses the brake pedal at this time (a scripted takeover).
    pub fn override_at(&mut self, t: f64) {
        self.override_at = Some(t);
    }

    /// The driver takes a control now (on demand).
    pub fn press(&mut self, kind: OverrideKind) {
        self.pressed = Some(kind);
    }

    /// The driver lets go; a scripted override that has begun also ends.
    pub fn release(&mut self) {
        self.pressed = None;
        self.override_at = None;
    }

    /// With each step, also send a frame with a bad checksum, a repeated
    /// (stale) counter, a wrong length and an unknown ID.
    pub fn inject_faults(&mut self) {
        self.inject_faults = true;
    }

    /// From scenario time `t` on, every counted frame repeats the last
    /// counter, as a sender whose counter is stuck would.
    pub fn freeze_counters_at(&mut self, t: f64) {
        self.frozen_counters_at = Some(t);
    }

    /// From scenario time `t` on, VEHICLE_SPEED reads `bias` m/s high.
    pub fn bias_speed_from(&mut self, t: f64, bias: f64) {
        self.speed_bias_from = Some((t, bias));
    }

    /// From scenario time `t` on, the message `name` is no longer sent.
    pub fn silence_from(&mut self, t: f64, name: &str) {
        self.silenced_from = Some((t, name.to_string()));
    }

    pub fn engaged(&self) -> bool {
        self.engaged
    }

    pub fn time(&self) -> f64 {
        self.world.time()
    }

    pub fn state(&self) -> VehicleState {
        self.world.state()
    }

    /// The route is well behind the car (2 m past its end, so the controller,
    /// which stops at 0.5 m before the end by its own noisy position, ends first).
    pub fn finished(&self) -> bool {
        let scenario = self.world.scenario();
        self.s >= scenario.road.length() + 2.0 || self.time() >= scenario.max_time_s
    }

    fn overriding(&self) -> Option<OverrideKind> {
        self.pressed.or(self
            .override_at
            .is_some_and(|t| self.time() >= t)
            .then_some(OverrideKind::Brake))
    }

    /// The driver has taken the brake or the wheel: the DBW module hands
    /// everything back (the accelerator only takes the pedals, see
    /// `actuators`).
    fn driver_has_all(&self) -> bool {
        matches!(
            self.overriding(),
            Some(OverrideKind::Brake | OverrideKind::Steer)
        )
    }

    /// Takes one received frame; bad ones are dropped (and counted by the checker).
    pub fn handle(&mut self, frame: &CanFrame) {
        let FrameCheck::Accepted(v) = self.rx.check(frame) else {
            return;
        };
        let name = self
            .dbc
            .message_by_id(frame.id)
            .map(|m| m.name.as_str())
            .unwrap_or("");
        let get = |k: &str| v.get(k).copied().unwrap_or(0.0);
        match name {
            "DBW_ENABLE" if get("DISABLE_REQ") > 0.5 => self.engaged = false,
            "DBW_ENABLE" if get("ENABLE_REQ") > 0.5 && !self.driver_has_all() => {
                self.engaged = true
            }
            "ACCEL_CMD" => {
                self.accel = get("ACCEL_CMD");
                self.pedals_enabled = get("ACCEL_ENABLE") > 0.5;
            }
            "BRAKE_CMD" => self.brake = get("BRAKE_DECEL_CMD"),
            "STEER_CMD" => self.steer = get("STEER_ANGLE_CMD"),
            _ => {}
        }
    }

    /// Advances the car by `dt` and returns the feedback frames of this period.
    pub fn step(&mut self, dt: f64) -> Result<Vec<CanFrame>, DbcError> {
        if self.overriding().is_some() {
            self.override_began.get_or_insert(self.time());
        }
        if self.driver_has_all() {
            self.engaged = false;
        }
        let cmd = self.actuators();
        // dt = 0 publishes the current state without running scenario time.
        if dt > 0.0 {
            self.world.advance(cmd, dt);
        }
        let truth = self.world.truth();
        self.s = truth.on_road.s;
        self.max_lateral_error = self.max_lateral_error.max(truth.on_reference.e_y.abs());
        if dt > 0.0 {
            self.samples.push(self.world.sample(&truth, cmd, 0.0));
        }
        let readings = match self.readings_now {
            Some(r) if dt == 0.0 => r,
            _ => self.world.sense(&truth),
        };
        self.readings_now = Some(readings);
        let mut frames = self.feedback(&truth.state, &readings)?;
        if self.inject_faults {
            let status = frames.pop();
            let faulty = bad_frames(&frames);
            frames.extend(faulty);
            frames.extend(status);
        }
        if self.frozen_counters_at.is_none_or(|t| self.time() < t) {
            self.counter = (self.counter + 1) % 16;
        }
        Ok(frames)
    }

    /// What the actuators get: the controller's commands while engaged;
    /// disengaged, the driver has the car: here they brake gently and hold
    /// the wheel.
    fn actuators(&self) -> Actuators {
        let st = self.world.state();
        if self.engaged {
            let accel = if self.overriding() == Some(OverrideKind::Accel) {
                DRIVER_PEDAL_MPS2
            } else if self.pedals_enabled {
                self.accel - self.brake
            } else {
                0.0
            };
            Actuators {
                accel,
                steer: self.steer,
            }
        } else {
            Actuators {
                accel: if st.vx > 0.0 { -1.0 } else { 0.0 },
                steer: st.steer,
            }
        }
    }

    /// This period's feedback frames; DBW_STATUS comes last: in lock-step
    /// co-simulation it closes the step.
    fn feedback(&self, st: &VehicleState, r: &Readings) -> Result<Vec<CanFrame>, DbcError> {
        let override_now = self.overriding();
        let flag = |k: OverrideKind| if override_now == Some(k) { 1.0 } else { 0.0 };
        let dbc = &self.dbc;
        let c = self.counter;
        let (lead_valid, lead_gap, lead_speed) =
            r.lead.map_or((0.0, 0.0, 0.0), |(g, v)| (1.0, g, v));
        let bias = self
            .speed_bias_from
            .filter(|(t, _)| self.time() >= *t)
            .map_or(0.0, |(_, b)| b);
        let mut frames = vec![
            encode_counted(
                dbc,
                "VEHICLE_SPEED",
                &[("VEHICLE_SPEED", (r.speed_mps + bias).max(0.0))],
                c,
            )?,
            dbc.encode(
                "WHEEL_SPEEDS",
                &[
                    ("WHEEL_SPEED_FL", st.vx),
                    ("WHEEL_SPEED_FR", st.vx),
                    ("WHEEL_SPEED_RL", st.vx),
                    ("WHEEL_SPEED_RR", st.vx),
                ],
            )?,
            encode_counted(
                dbc,
                "IMU",
                &[
                    ("YAW_RATE", st.r),
                    ("ACCEL_LONG", st.ax),
                    ("ACCEL_LAT", st.ay),
                ],
                c,
            )?,
            encode_counted(
                dbc,
                "STEER_FEEDBACK",
                &[
                    ("STEER_ANGLE", r.steer_rad),
                    (
                        "DRIVER_TORQUE",
                        DRIVER_TORQUE_NM * flag(OverrideKind::Steer),
                    ),
                ],
                c,
            )?,
            dbc.encode("INS_POSITION", &[("POS_X", r.x), ("POS_Y", r.y)])?,
            encode_counted(
                dbc,
                "INS_MOTION",
                &[("HEADING", r.heading), ("COURSE_SLIP", r.course_slip)],
                c,
            )?,
            encode_counted(
                dbc,
                "RADAR_LEAD",
                &[
                    ("LEAD_VALID", lead_valid),
                    ("LEAD_GAP", lead_gap),
                    ("LEAD_SPEED", lead_speed),
                ],
                c,
            )?,
            encode_counted(
                dbc,
                "DBW_STATUS",
                &[
                    ("DBW_READY", 1.0),
                    ("ENGAGED", if self.engaged { 1.0 } else { 0.0 }),
                    ("OVERRIDE_BRAKE", flag(OverrideKind::Brake)),
                    ("OVERRIDE_ACCEL", flag(OverrideKind::Accel)),
                    ("OVERRIDE_STEER", flag(OverrideKind::Steer)),
                ],
                c,
            )?,
        ];
        if let Some((t, name)) = &self.silenced_from
            && self.time() >= *t
            && let Ok(m) = dbc.message(name)
        {
            let id = m.id;
            frames.retain(|f| f.id != id);
        }
        Ok(frames)
    }
}

/// What a driver's foot on the accelerator asks of the car, m/s² (our
/// choice: a firm but ordinary press, inside every passenger's tolerance
/// in `profiles/study/`).
const DRIVER_PEDAL_MPS2: f64 = 1.0;

/// The torque a driver who takes the wheel puts on it, Nm (our choice: well
/// above the live loop's 3 Nm override threshold in assets/vehicle/safety.toml,
/// a firm grip's torque on a passenger car's wheel).
const DRIVER_TORQUE_NM: f64 = 5.0;

/// One frame of each fault kind, made from this step's good frames (which
/// have already gone out, so a copy's counter is stale).
fn bad_frames(good: &[CanFrame]) -> Vec<CanFrame> {
    let mut out = Vec::new();
    if let Some(speed) = good.first() {
        let mut bad_sum = speed.clone();
        bad_sum.data[0] ^= 0x01;
        out.push(bad_sum);
        let mut short = speed.clone();
        short.data.pop();
        out.push(short);
    }
    if let Some(imu) = good.get(2) {
        out.push(imu.clone());
    }
    out.push(CanFrame {
        id: 0x7AB,
        extended: false,
        data: vec![0xDE, 0xAD, 0xBE, 0xEF],
    });
    out
}

/// Runs the node against a link in lock-step with a `LiveLoop` in
/// `Pacing::Lockstep`: each step waits for the loop's commands of the tick
/// (STEER_CMD is the last of them), then advances the car and answers with
/// the feedback. Until the loop engages, scenario time does not run. It
/// returns when the route is done, the controller has gone quiet or the link
/// closes.
pub fn run_lockstep(
    mut node: SimVehicleNode,
    link: &mut dyn CanTransport,
    mut options: NodeRunOptions,
) -> SimVehicleNode {
    let steer_cmd = node.dbc.message("STEER_CMD").map_or(u32::MAX, |m| m.id);
    let mut next_step = Instant::now();
    let mut last_heard = Instant::now();
    let mut ever_engaged = false;
    loop {
        ever_engaged |= node.engaged();
        // Once a trip has begun, a controller that says nothing for this long
        // is gone (after a takeover it stops sending too).
        if ever_engaged && last_heard.elapsed() > Duration::from_secs(2) {
            return node;
        }
        while let Some(cmd) = options.commands.as_ref().and_then(|c| c.try_recv().ok()) {
            match cmd {
                NodeCommand::Override(kind) => node.press(kind),
                NodeCommand::Release => node.release(),
            }
        }
        let engaged = node.engaged();
        let patience = if engaged {
            Duration::from_secs(2)
        } else {
            Duration::from_millis(5)
        };
        let until = Instant::now() + patience;
        loop {
            match link.recv(until.saturating_duration_since(Instant::now())) {
                Ok(Some(f)) => {
                    last_heard = Instant::now();
                    node.handle(&f);
                    // A step closes on the controller's steering command, or
                    // on its engage request: the step that answers it runs no
                    // time, so that the first period the car drives is the
                    // first one commanded (a period driven on the patience
                    // timer would depend on which end the host ran first).
                    if f.id == steer_cmd || (!engaged && node.engaged()) {
                        break;
                    }
                }
                // Engaged and no commands within the patience: the controller
                // is gone (a real DBW node's command timeout); the trip is over.
                Ok(None) if engaged => return node,
                Ok(None) => break,
                Err(_) => return node,
            }
            if Instant::now() >= until {
                break;
            }
        }
        let dt = if engaged { 0.02 } else { 0.0 };
        if options.real_time && dt > 0.0 {
            next_step += Duration::from_secs_f64(dt);
            std::thread::sleep(next_step.saturating_duration_since(Instant::now()));
        } else {
            next_step = Instant::now();
        }
        let Ok(frames) = node.step(dt) else {
            return node;
        };
        if dt > 0.0
            && let (Some(observe), Some(sample)) = (options.observer.as_mut(), node.samples.last())
        {
            match observe(sample) {
                Some(NodeCommand::Override(kind)) => node.press(kind),
                Some(NodeCommand::Release) => node.release(),
                None => {}
            }
        }
        if options.silent_after.is_none_or(|t| node.time() < t) {
            for f in &frames {
                if link.send(f).is_err() {
                    return node;
                }
            }
        }
        if node.finished() {
            return node;
        }
    }
}
