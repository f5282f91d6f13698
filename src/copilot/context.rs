//! Everything the co-pilot reads from `assets/` to drive: the envelope, the
//! controllers, the vehicle, the weather table and the scenarios.

use tokio::sync::watch;

use crate::assets::AssetError;
use crate::can::Dbc;
use crate::can::transport::CanTransport;
use crate::control::ControllerConfig;
use crate::policy::{ActionMatrix, Envelope};
use crate::sim::{Scenario, ScenarioError, VehicleParams, WeatherTable};
use crate::vehicle::{LiveLoop, SafetyLayer, SafetyLimits};

/// Loaded once at start-up; shared by the screen, the subcommands and the
/// evaluations.
pub struct AppContext {
    pub envelope: Envelope,
    pub controller: ControllerConfig,
    pub vehicle: VehicleParams,
    pub weather: WeatherTable,
    pub scenarios: Vec<Scenario>,
    /// The safety layer's limits, one copy for every trip.
    pub safety: SafetyLimits,
}

impl AppContext {
    pub fn shipped() -> Result<AppContext, ScenarioError> {
        let load = || -> Result<_, AssetError> {
            Ok((
                Envelope::shipped()?,
                ControllerConfig::shipped()?,
                VehicleParams::shipped()?,
                WeatherTable::shipped()?,
                SafetyLimits::shipped()?,
            ))
        };
        let (envelope, controller, vehicle, weather, safety) = load()?;
        Ok(AppContext {
            envelope,
            controller,
            vehicle,
            weather,
            scenarios: Scenario::all()?,
            safety,
        })
    }

    /// The live loop for one trip of `scenario` over `link`, wired with this
    /// context's controller, envelope and vehicle. `TripRunner` adds the
    /// pacing, the road reading, telemetry and commands.
    pub(crate) fn live_loop(
        &self,
        link: Box<dyn CanTransport>,
        dbc: Dbc,
        limits: SafetyLimits,
        scenario: &Scenario,
        matrix: watch::Receiver<ActionMatrix>,
    ) -> LiveLoop {
        LiveLoop::new(
            link,
            dbc.clone(),
            SafetyLayer::new(dbc, limits, self.vehicle.chassis()),
            &self.controller,
            self.envelope.clone(),
            scenario.clone(),
            self.vehicle.clone(),
            matrix,
            1.0,
        )
    }

    /// Control ticks after which a live trip of `scenario` is given up: the
    /// scenario's time limit plus 10 s (500 ticks) for engaging and stopping.
    pub(crate) fn max_ticks(&self, scenario: &Scenario) -> u64 {
        (scenario.max_time_s / self.controller.control_period_s) as u64 + 500
    }
}
