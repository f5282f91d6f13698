//! The scene analyser on real road photos (../shared/external/photos: a
//! nuScenes rain frame, a DAWN snow storm and dense fog, a clear-day street),
//! not only on our synthetic frames. The photos are a check, never training
//! data, and are read from the shared folder, not copied into the project.

use std::path::Path;

use drivetune::scene::{analyse, load_frame};
use drivetune::sim::Weather;

#[test]
fn real_photos_are_read_as_their_weather() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/external/photos");
    if !dir.is_dir() {
        eprintln!("SKIPPED: {} is not there", dir.display());
        return;
    }
    let mut wrong = Vec::new();
    for (file, expected) in [
        ("rain_nuscenes_cam_front.jpg", Weather::Rain),
        ("snow_dawn_snow_storm_004.jpg", Weather::Snow),
        ("fog_dawn_foggy_049.jpg", Weather::Fog),
        ("clear_day_street_bus.jpg", Weather::Sunny),
    ] {
        let frame = load_frame(&dir.join(file)).unwrap();
        let (scene, features) = analyse(&frame);
        eprintln!("{file}: {} ({features:?})", scene.weather);
        if scene.weather != expected {
            wrong.push(format!(
                "{file}: read {} (expected {expected})",
                scene.weather
            ));
        }
    }
    assert!(wrong.is_empty(), "{wrong:?}");
}
