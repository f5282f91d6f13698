//! `ask` with the built-in model: one decision including scene analysis of a
//! 1280x720 camera frame, with the lexicon alone and with the learned reader
//! (all-MiniLM-L6-v2 through llama.cpp, when `models/` has it). Criterion gives
//! the distribution's centre; the p50 / p99 over timed decisions are printed as
//! well (the goal is on p99: 20 ms including the encoder).

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};

use drivetune::domain::ScenarioKind;
use drivetune::policy::{BuiltinModel, Envelope, PolicyInput, decide, system_message};
use drivetune::scene::synth::{DrawStyle, render};
use drivetune::sim::Weather;

fn ask(c: &mut Criterion) {
    let lexicon = BuiltinModel::shipped().unwrap();
    run(c, "ask_builtin_1280x720", &lexicon, 2000);
    let path = drivetune::memory::MiniLmEmbedder::default_path();
    match drivetune::onboard::open_understanding(&path) {
        Ok(u) => {
            let learned = BuiltinModel::shipped().unwrap().with_understanding(u);
            run(c, "ask_builtin_learned_1280x720", &learned, 500);
        }
        Err(e) => println!("ask_builtin_learned_1280x720 skipped: {e}"),
    }
}

fn run(c: &mut Criterion, name: &str, model: &BuiltinModel, n: usize) {
    let env = Envelope::shipped().unwrap();
    let frame = render(
        ScenarioKind::LeftTurn,
        Weather::Rain,
        DrawStyle::Shipped,
        7,
        1280,
        720,
    );
    let system = system_message(env.ranges(), "demo", Some(ScenarioKind::LeftTurn), "camera");
    let current = env.ranges().default_matrix();
    let once = || {
        let input = PolicyInput {
            instruction: "I'm late for my flight, but please don't throw me around in the turn",
            system_message: &system,
            frame: Some(&frame),
            scene_hint: None,
            history: &[],
            scenario: Some(ScenarioKind::LeftTurn),
        };
        decide(model, &env, &current, &input).unwrap()
    };
    c.bench_function(name, |b| b.iter(|| black_box(once())));

    let mut times: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            black_box(once());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(|a, b| a.total_cmp(b));
    println!(
        "{name} latency over {} decisions: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        times.len(),
        times[times.len() / 2],
        times[times.len() * 99 / 100],
        times[times.len() - 1]
    );
}

criterion_group!(benches, ask);
criterion_main!(benches);
