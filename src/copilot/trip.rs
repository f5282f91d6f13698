//! One trip: the vehicle (the simulated car on an in-process CAN bus, or a
//! car on a CAN link), the live loop on its own thread, and what came of it.
//! The screen, `drivetune drive` and the study all start trips here.

use std::sync::mpsc as std_mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use thiserror::Error;
use tokio::sync::watch;

use super::AppContext;
use crate::can::Dbc;
use crate::can::transport::{CanTransport, LinkSpec, TransportError, in_process_pair, open};
use crate::control::RoadEstimate;
use crate::policy::ActionMatrix;
use crate::sim::{NodeRunOptions, Observer, Scenario, SimVehicleNode, Weather, run_lockstep};
use crate::vehicle::{LiveLoop, LiveReport, LoopCommand, Pacing, Telemetry};

#[derive(Debug, Error)]
pub enum TripError {
    #[error(transparent)]
    Link(#[from] TransportError),
    #[error("asset: {0}")]
    Asset(String),
    #[error("the simulated vehicle thread failed")]
    NodeFailed,
}

/// The simulated car: its world's weather, the sensor-noise seed, and how it
/// is paced.
pub struct SimulatedCar {
    pub weather: Weather,
    pub seed: u64,
    /// Step no faster than the wall clock, as a real car would (the screen).
    pub real_time: bool,
    /// Sees every step and may answer with a driver command (the study's passenger).
    pub observer: Option<Observer>,
}

impl SimulatedCar {
    pub fn new(weather: Weather, seed: u64) -> SimulatedCar {
        SimulatedCar {
            weather,
            seed,
            real_time: false,
            observer: None,
        }
    }
}

/// Which car the trip drives.
pub enum Vehicle {
    Simulated(SimulatedCar),
    Link(LinkSpec),
}

/// How long a lock-step tick waits for the node's status frame.
const LOCKSTEP_TIMEOUT: Duration = Duration::from_millis(500);

/// What a trip came to: the live loop's report and, for the simulated car,
/// the node (whose log holds the ground truth for metrics).
pub struct TripResult {
    pub report: LiveReport,
    pub node: Option<SimVehicleNode>,
}

/// A trip ready to run: the link is open and the simulated car (if any) is
/// waiting for the controller on its own thread.
pub struct TripRunner {
    live: LiveLoop,
    node: Option<JoinHandle<SimVehicleNode>>,
    max_ticks: u64,
}

impl TripRunner {
    /// The matrix in force comes from `matrix` (the decision updates it during
    /// the trip). A simulated car is driven in lock-step, a link in real time.
    pub fn new(
        ctx: &AppContext,
        scenario: &Scenario,
        vehicle: Vehicle,
        matrix: watch::Receiver<ActionMatrix>,
    ) -> Result<TripRunner, TripError> {
        let dbc = Dbc::shipped().map_err(|e| TripError::Asset(e.to_string()))?;
        let limits = ctx.safety.clone();
        let (link, node, pacing): (Box<dyn CanTransport>, _, _) = match vehicle {
            Vehicle::Link(spec) => (open(&spec)?, None, Pacing::RealTime),
            Vehicle::Simulated(car) => {
                let (controller_end, mut vehicle_end) = in_process_pair();
                let node = SimVehicleNode::new(
                    dbc.clone(),
                    scenario.clone(),
                    ctx.weather.get(car.weather),
                    ctx.vehicle.clone(),
                    car.seed,
                );
                let options = NodeRunOptions {
                    real_time: car.real_time,
                    observer: car.observer,
                    ..NodeRunOptions::default()
                };
                let thread =
                    std::thread::spawn(move || run_lockstep(node, &mut vehicle_end, options));
                let pacing = Pacing::Lockstep {
                    timeout: LOCKSTEP_TIMEOUT,
                };
                (Box::new(controller_end), Some(thread), pacing)
            }
        };
        let live = ctx
            .live_loop(link, dbc, limits, scenario, matrix)
            .with_pacing(pacing);
        Ok(TripRunner {
            live,
            node,
            max_ticks: ctx.max_ticks(scenario),
        })
    }

    /// Run the control loop's thread in the real-time mode (SCHED_FIFO,
    /// locked memory) as far as the system allows; the report says what it got.
    pub fn realtime(mut self, on: bool) -> TripRunner {
        self.live = self.live.with_realtime(on);
        self
    }

    /// Pace by the simulator's steps even on a link (co-simulation).
    pub fn lockstep(mut self) -> TripRunner {
        self.live = self.live.with_pacing(Pacing::Lockstep {
            timeout: LOCKSTEP_TIMEOUT,
        });
        self
    }

    /// The planner's road inputs, from the scene the co-pilot read.
    pub fn with_road(mut self, road: Option<RoadEstimate>) -> TripRunner {
        if let Some(r) = road {
            self.live = self.live.with_road(r);
        }
        self
    }

    pub(crate) fn with_telemetry(mut self, tx: watch::Sender<Telemetry>) -> TripRunner {
        self.live = self.live.with_telemetry(tx);
        self
    }

    pub(crate) fn with_commands(mut self, rx: std_mpsc::Receiver<LoopCommand>) -> TripRunner {
        self.live = self.live.with_commands(rx);
        self
    }

    /// Drives the trip on this thread until it ends.
    pub fn run(self) -> Result<TripResult, TripError> {
        let TripRunner {
            mut live,
            node,
            max_ticks,
        } = self;
        let report = live.run(max_ticks);
        drop(live); // closes the link: the node returns at once
        let node = match node {
            Some(h) => Some(h.join().map_err(|_| TripError::NodeFailed)?),
            None => None,
        };
        Ok(TripResult { report, node })
    }

    /// Drives the trip on its own thread; `done` gets what came of it.
    pub fn spawn(
        self,
        done: impl FnOnce(Result<TripResult, TripError>) + Send + 'static,
    ) -> JoinHandle<()> {
        std::thread::spawn(move || done(self.run()))
    }
}
