//! The co-pilot pipeline itself: a `Session` deciding with and without
//! memory, with a camera frame, with a memory that fails; a `TripRunner`
//! driving in-process and over UDP.

use std::sync::Arc;

use crate::common::{drivetune, json_output};

use drivetune::can::transport::{LinkSpec, open};
use drivetune::copilot::{
    AppContext, Camera, Passenger, Session, SimulatedCar, Situation, TripRunner, Vehicle,
};
use drivetune::domain::ScenarioKind;
use drivetune::memory::{Embedder, HashEmbedder, MemoryStore, Outcome};
use drivetune::policy::{BuiltinModel, Style};
use drivetune::scene::synth::{DrawStyle, render};
use drivetune::sim::{NodeRunOptions, SimVehicleNode, run_lockstep};
use drivetune::sim::{Scenario, Weather};
use drivetune::vehicle::LoopEnd;

fn session() -> Session {
    let ctx = AppContext::shipped().unwrap();
    Session::new(
        Passenger::new("robin", "Robin"),
        Arc::new(BuiltinModel::shipped().unwrap()),
        ctx.envelope.clone(),
    )
}

async fn store(dir: &std::path::Path) -> Arc<MemoryStore> {
    let embedder: Arc<dyn Embedder> = Arc::new(HashEmbedder::shipped().unwrap());
    Arc::new(
        MemoryStore::open(dir.to_str().unwrap(), embedder)
            .await
            .unwrap(),
    )
}

fn left_turn(weather: Weather) -> Situation {
    Situation::new(Some(ScenarioKind::LeftTurn), Some(weather))
}

#[tokio::test]
async fn decides_without_memory_and_stays_in_the_envelope() {
    let s = session();
    let start = s.envelope().ranges().default_matrix();
    let d = s
        .decide("I'm late for my flight", &left_turn(Weather::Sunny), &start)
        .await
        .unwrap();
    assert_eq!(d.policy.style, Style::Aggressive);
    assert!(d.retrieved.is_empty());
    assert!(d.memory_note.is_none());
    assert!(s.envelope().contains(&d.policy.matrix));
    // No camera: the scene is what the weather implies, and says so.
    assert!(!d.scene_from_frame);
    assert!(d.system_message.contains("Robin"));
    // An empty request is an error, not a decision.
    assert!(
        s.decide("  ", &left_turn(Weather::Sunny), &start)
            .await
            .is_err()
    );
}

#[tokio::test]
async fn the_frame_wins_over_the_weather_variable() {
    // The world's weather variable says sunny; the camera shows fog.
    let fog = render(
        ScenarioKind::LeftTurn,
        Weather::Fog,
        DrawStyle::Shipped,
        7,
        320,
        180,
    );
    let s = session().with_camera(Camera::Still(Arc::new(fog)));
    let start = s.envelope().ranges().default_matrix();
    let at = left_turn(Weather::Sunny);
    let d = s.decide("drive normally", &at, &start).await.unwrap();
    assert!(d.scene_from_frame);
    assert_eq!(d.policy.scene_description.weather, Weather::Fog);
    assert!(d.system_message.contains("fog"), "{}", d.system_message);
    // The planner is told what the frame shows, not the sunny variable.
    let road = s.camera().road(&at);
    assert!(road.visibility_m < 100.0, "{road:?}");
    assert!(road.friction < 0.9, "{road:?}");
    // The simulated camera draws the world's weather, and the analyser reads it.
    let sim = session().with_camera(Camera::simulated());
    let d = sim
        .decide("drive normally", &left_turn(Weather::Snow), &start)
        .await
        .unwrap();
    assert!(d.scene_from_frame);
    assert_eq!(d.policy.scene_description.weather, Weather::Snow);
}

#[tokio::test]
async fn a_rated_trip_comes_back_as_history_for_the_next_decision() {
    let dir = tempfile::tempdir().unwrap();
    let s = session().with_memory(Some(store(dir.path()).await));
    let start = s.envelope().ranges().default_matrix();
    let at = left_turn(Weather::Sunny);
    let first = s
        .decide("take the turn slowly please", &at, &start)
        .await
        .unwrap();
    assert!(first.retrieved.is_empty());
    let id = s
        .remember(s.entry_for("take the turn slowly please", &first))
        .await
        .unwrap();
    let outcome = Outcome {
        rating: Some(2),
        feedback: Some("still too fast".into()),
        ..Outcome::default()
    };
    s.finish(&id, &outcome).await.unwrap();
    let next = s.decide("take the turn slowly", &at, &start).await.unwrap();
    let back = next
        .retrieved
        .iter()
        .find(|r| r.entry.id == id)
        .expect("the rated trip is retrieved");
    assert_eq!(back.entry.rating, Some(2));
    assert_eq!(back.entry.scenario.as_deref(), Some("left_turn"));
    assert_eq!(back.entry.style.as_deref(), Some("conservative"));
}

#[tokio::test]
async fn a_failing_memory_does_not_stop_the_ride_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let store = store(dir.path()).await;
    let s = session().with_memory(Some(store.clone()));
    let start = s.envelope().ranges().default_matrix();
    let at = left_turn(Weather::Sunny);
    let d = s.decide("smooth ride please", &at, &start).await.unwrap();
    s.remember(s.entry_for("smooth ride please", &d))
        .await
        .unwrap();
    // Damage the passenger's table under the running session.
    let data = dir.path().join("passenger_robin.lance").join("data");
    for f in std::fs::read_dir(&data).unwrap() {
        std::fs::write(f.unwrap().path(), b"this is not a lance file").unwrap();
    }
    let fresh = session().with_memory(Some(
        MemoryStore::open(
            dir.path().to_str().unwrap(),
            Arc::new(HashEmbedder::shipped().unwrap()),
        )
        .await
        .map(Arc::new)
        .unwrap(),
    ));
    let d = fresh
        .decide("smooth ride please", &at, &start)
        .await
        .unwrap();
    assert_eq!(d.policy.style, Style::Conservative);
    assert!(d.retrieved.is_empty());
    let note = d.memory_note.clone().expect("the failure is reported");
    assert!(note.contains("memory unavailable"), "{note}");
    assert!(note.contains("robin"), "{note}");
    // Without a store, remembering is a clear error.
    assert!(session().remember(fresh.entry_for("x", &d)).await.is_err());
}

#[test]
fn a_trip_runs_in_process() {
    let ctx = AppContext::shipped().unwrap();
    let sc = Scenario::by_name("acceleration").unwrap();
    let (_tx, rx) = tokio::sync::watch::channel(ctx.envelope.ranges().default_matrix());
    let road = Camera::simulated().road(&Situation::new(Some(ScenarioKind::Acceleration), None));
    let trip = TripRunner::new(
        &ctx,
        &sc,
        Vehicle::Simulated(SimulatedCar::new(Weather::Sunny, 1)),
        rx,
    )
    .unwrap()
    .with_road(Some(road))
    .run()
    .unwrap();
    assert_eq!(trip.report.end, LoopEnd::RouteDone);
    let node = trip.node.expect("the simulated car comes back");
    assert!(node.time() > 10.0, "{}", node.time());
}

#[test]
fn a_trip_runs_over_udp_against_a_simulated_car_on_its_own_thread() {
    let ctx = AppContext::shipped().unwrap();
    let sc = Scenario::by_name("acceleration").unwrap();
    let mut listen = open(&"udp-listen:127.0.0.1:0".parse::<LinkSpec>().unwrap()).unwrap();
    let addr = listen
        .describe()
        .split("udp-listen:")
        .nth(1)
        .unwrap()
        .to_string();
    let node = SimVehicleNode::new(
        drivetune::can::Dbc::shipped().unwrap(),
        sc.clone(),
        ctx.weather.get(Weather::Sunny),
        ctx.vehicle.clone(),
        1,
    );
    let car = std::thread::spawn(move || {
        run_lockstep(node, listen.as_mut(), NodeRunOptions::default()).time()
    });
    let (_tx, rx) = tokio::sync::watch::channel(ctx.envelope.ranges().default_matrix());
    let link: LinkSpec = format!("udp:{addr}").parse().unwrap();
    let trip = TripRunner::new(&ctx, &sc, Vehicle::Link(link), rx)
        .unwrap()
        .lockstep()
        .run()
        .unwrap();
    assert_eq!(trip.report.end, LoopEnd::RouteDone);
    assert!(trip.node.is_none());
    assert!(trip.report.frames_received > 500);
    assert!(car.join().unwrap() > 10.0);
}

#[test]
fn drive_plans_with_the_road_its_camera_reads() {
    let road_of = |args: &[&str]| {
        let v = json_output(
            drivetune("copilot")
                .args(["drive", "--scenario", "acceleration", "--json"])
                .args(args),
        );
        assert_eq!(v["end"], "route_done", "{v}");
        (
            v["road"]["visibility_m"].as_f64().unwrap(),
            v["road"]["friction"].as_f64().unwrap(),
        )
    };
    // The simulated car's camera in fog: short sight, wet-road grip.
    let (vis, mu) = road_of(&["--weather", "fog"]);
    assert!(vis < 100.0 && (mu - 0.6).abs() < 1e-9, "{vis} {mu}");
    // A still picture given beats the world's weather: a snow frame on a sunny drive.
    let snow = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/scenes/synthetic_acceleration_snow.jpg"
    );
    let (_, mu) = road_of(&["--weather", "sunny", "--image", snow]);
    assert!((mu - 0.35).abs() < 1e-9, "{mu}");
}
