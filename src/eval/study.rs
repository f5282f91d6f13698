//! The paper's human-in-the-loop experiments with simulated passengers:
//! takeover rate by directness level (baseline vs the system), the memory
//! ablation (baseline / without memory / with memory), and per-metric
//! ratings with a one-sided Wilcoxon signed-rank test.
//!
//! Every trip runs through the real live loop over an in-process CAN bus
//! against the simulated vehicle node; a passenger's takeover is a driver
//! override on that node, so the loop detects and records it itself.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use serde::Serialize;
use thiserror::Error;

use super::drive::DriveContext;
use super::passenger::{Discomfort, PassengerError, Rider, SimulatedPassenger, StudyConfig};
use super::plot::{BarGroup, bar_chart_svg};
use super::stats::{Wilcoxon, wilcoxon_greater};
use crate::control::RoadEstimate;
use crate::copilot::{
    Camera, Decision, Passenger, Session, SimulatedCar, Situation, TripRunner, Vehicle,
};
use crate::domain::ScenarioKind;
use crate::memory::{HashEmbedder, MemoryStore, Outcome};
use crate::policy::{ActionMatrix, Envelope, PolicyModel, Style};
use crate::sim::{Scenario, Weather};
use crate::vehicle::LiveReport;

#[derive(Debug, Error)]
pub enum StudyError {
    #[error(transparent)]
    Passenger(#[from] PassengerError),
    #[error("{0}")]
    Setup(String),
    #[error("memory: {0}")]
    Memory(String),
    #[error("{path}: {why}")]
    Write { path: String, why: String },
}

/// How each instruction-scenario pair is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Arm {
    /// The default matrix, whatever is said.
    Baseline,
    /// The system, with an empty memory every time.
    WithoutMemory,
    /// The system, with the passenger's memory growing over the session.
    WithMemory,
}

impl Arm {
    /// As the report and the log files spell it.
    pub fn name(self) -> &'static str {
        match self {
            Arm::Baseline => "baseline",
            Arm::WithoutMemory => "without_memory",
            Arm::WithMemory => "with_memory",
        }
    }
}

pub struct StudyOptions {
    pub trips_per_instruction: usize,
    /// Drive the with-memory arm too (the ablation needs it).
    pub memory: bool,
    pub seed: u64,
    pub weather: Weather,
    /// Retrieved history entries per decision.
    pub k: usize,
    /// Where each passenger's LanceDB memory and the takeover trips' candump logs go.
    pub work_dir: PathBuf,
    /// Passengers driven at once.
    pub threads: usize,
    /// Called after each trip with (trips done, trips in all).
    pub progress: Option<Box<dyn Fn(usize, usize) + Sync>>,
}

/// Per-aspect ratings 1-5, as the paper asked its passengers.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Ratings {
    pub overall: u8,
    pub comfort: u8,
    pub safety: u8,
    pub efficiency: u8,
}

#[derive(Debug, Clone, Serialize)]
pub struct StudyTrip {
    pub passenger: String,
    pub instruction: String,
    pub level: u8,
    pub scenario: ScenarioKind,
    pub repetition: usize,
    pub arm: Arm,
    /// What the passenger wanted (hidden from the policy) and what it chose.
    pub style_wanted: Style,
    pub style_chosen: Option<Style>,
    pub matrix: ActionMatrix,
    /// Detected by the live loop (a driver override on the CAN bus).
    pub takeover: bool,
    pub takeover_reason: Option<String>,
    /// What made the passenger take over (the simulation's own knowledge).
    pub felt: Option<Discomfort>,
    pub ratings: Ratings,
    pub words: String,
    /// The trip's candump log, kept for trips with a takeover.
    pub candump_log: Option<String>,
    /// The memory row this trip wrote (with-memory arm).
    pub memory_id: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LevelRates {
    pub baseline: f64,
    pub system: f64,
    /// (baseline - system) / baseline, %.
    pub reduction: Option<f64>,
    pub trips: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct MetricTest {
    pub baseline_median: f64,
    pub system_median: f64,
    pub wilcoxon: Wilcoxon,
}

#[derive(Debug, Clone, Serialize)]
pub struct StudyReport {
    pub policy: String,
    pub passengers: usize,
    pub seed: u64,
    pub trips: Vec<StudyTrip>,
    /// Takeover rates in %, `by_level."1".baseline` etc.
    pub takeover_rate: TakeoverRates,
    /// Takeover rates in % over all trips of each arm.
    pub ablation: BTreeMap<String, f64>,
    /// The system (with memory when driven) against the baseline, per aspect.
    pub ratings: BTreeMap<String, MetricTest>,
    pub elapsed_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TakeoverRates {
    pub by_level: BTreeMap<String, LevelRates>,
    pub overall: LevelRates,
}

/// The system under test as the study sees it.
pub struct StudySystem {
    pub model: Arc<dyn PolicyModel>,
    pub envelope: Envelope,
}

fn aspect_ratings(rider: &Rider, overall: u8, config: &StudyConfig) -> Ratings {
    let worst = |ds: &[Discomfort]| {
        rider
            .peaks
            .iter()
            .filter(|(d, _)| ds.contains(d))
            .map(|(_, r)| *r)
            .fold(0.0_f64, f64::max)
    };
    let cause = rider.took_over.map(|t| t.1);
    let aspect = |ds: &[Discomfort]| {
        if cause.is_some_and(|c| ds.contains(&c)) {
            1
        } else {
            config.rating_bounds.rating(worst(ds))
        }
    };
    Ratings {
        overall,
        comfort: aspect(&[
            Discomfort::Acceleration,
            Discomfort::Braking,
            Discomfort::Jerk,
            Discomfort::Lateral,
            Discomfort::LateralJerk,
        ]),
        safety: aspect(&[Discomfort::TooClose]),
        efficiency: aspect(&[Discomfort::TooSlow]),
    }
}

struct Driven {
    report: LiveReport,
    rider: Rider,
}

/// One trip through the live loop with the passenger in the car.
#[allow(clippy::too_many_arguments)]
fn drive_once(
    ctx: &DriveContext,
    scenario: &Scenario,
    weather: Weather,
    road: RoadEstimate,
    matrix: ActionMatrix,
    seed: u64,
    rider: Rider,
) -> Result<Driven, StudyError> {
    let rider = Arc::new(Mutex::new(rider));
    let watching = Arc::clone(&rider);
    let observer =
        Box::new(move |s: &crate::sim::Sample| watching.lock().ok().and_then(|mut r| r.feel(s)));
    let car = SimulatedCar {
        observer: Some(observer),
        ..SimulatedCar::new(weather, seed)
    };
    let (_matrix_tx, matrix_rx) = tokio::sync::watch::channel(matrix);
    let trip = TripRunner::new(ctx, scenario, Vehicle::Simulated(car), matrix_rx)
        .map_err(|e| StudyError::Setup(e.to_string()))?
        .with_road(Some(road))
        .run()
        .map_err(|e| StudyError::Setup(e.to_string()))?;
    let rider = Arc::try_unwrap(rider)
        .ok()
        .and_then(|m| m.into_inner().ok())
        .ok_or_else(|| StudyError::Setup("the passenger is still in the car".into()))?;
    Ok(Driven {
        report: trip.report,
        rider,
    })
}

/// The co-pilot's decision for one request, from the baseline matrix.
fn decide(
    rt: &tokio::runtime::Runtime,
    session: &Session,
    text: &str,
    at: &Situation,
) -> Result<Decision, StudyError> {
    let baseline = session.envelope().ranges().default_matrix();
    let d = rt
        .block_on(session.decide(text, at, &baseline))
        .map_err(|e| StudyError::Setup(format!("{text:?}: {e}")))?;
    // A study that quietly lost its memory would measure nothing.
    match &d.memory_note {
        Some(note) => Err(StudyError::Memory(note.clone())),
        None => Ok(d),
    }
}

/// The decision and how the passenger rated its trip, into their memory.
fn remember(
    rt: &tokio::runtime::Runtime,
    session: &Session,
    text: &str,
    d: &Decision,
    outcome: &Outcome,
) -> Result<String, StudyError> {
    let entry = session.entry_for(text, d);
    rt.block_on(async {
        let id = session.remember(entry).await?;
        session.finish(&id, outcome).await?;
        Ok::<_, crate::copilot::SessionError>(id)
    })
    .map_err(|e| StudyError::Memory(e.to_string()))
}

/// One rating aspect: its name and how to read it.
type Aspect = (&'static str, fn(&Ratings) -> u8);

/// Drives every passenger's instructions in each arm and reports.
pub fn run_study(
    passengers: &[SimulatedPassenger],
    system: Option<&StudySystem>,
    policy_name: &str,
    opts: &StudyOptions,
) -> Result<StudyReport, StudyError> {
    let started = std::time::Instant::now();
    let ctx = DriveContext::shipped().map_err(|e| StudyError::Setup(e.to_string()))?;
    let config = StudyConfig::shipped().map_err(|e| StudyError::Setup(e.to_string()))?;
    for p in passengers {
        for i in &p.instructions {
            Scenario::of(i.scenario)
                .map_err(|e| StudyError::Setup(format!("{}: {:?}: {e}", p.name, i.text)))?;
        }
    }
    let mut arms = vec![Arm::Baseline];
    if system.is_some() {
        arms.push(Arm::WithoutMemory);
        if opts.memory {
            arms.push(Arm::WithMemory);
        }
    }
    let total: usize = passengers
        .iter()
        .map(|p| p.instructions.len() * opts.trips_per_instruction.max(1) * arms.len())
        .sum();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results = super::map_on_threads(passengers, opts.threads, |i, p| {
        ride_passenger(p, i, system, &arms, &ctx, &config, opts, &done, total)
    });
    let mut trips = Vec::with_capacity(total);
    for r in results {
        trips.extend(r?);
    }
    Ok(summarise(
        trips,
        policy_name,
        passengers.len(),
        opts.seed,
        started.elapsed().as_secs_f64(),
    ))
}

#[allow(clippy::too_many_arguments)]
fn ride_passenger(
    p: &SimulatedPassenger,
    index: usize,
    system: Option<&StudySystem>,
    arms: &[Arm],
    ctx: &DriveContext,
    config: &StudyConfig,
    opts: &StudyOptions,
    done: &std::sync::atomic::AtomicUsize,
    total: usize,
) -> Result<Vec<StudyTrip>, StudyError> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| StudyError::Setup(e.to_string()))?;
    let store = if arms.contains(&Arm::WithMemory) {
        Some(empty_memory(&rt, opts, &p.name)?)
    } else {
        None
    };
    // The passenger's co-pilot, looking through the simulated camera; the arm
    // without memory is the same co-pilot with its memory left out.
    let camera = Camera::simulated();
    let sessions = system.map(|sys| {
        let with_memory = Session::new(
            Passenger::new(&p.name, &p.name),
            sys.model.clone(),
            sys.envelope.clone(),
        )
        .with_camera(camera.clone())
        .with_history_size(opts.k)
        .with_memory(store.map(Arc::new));
        let without = with_memory.clone().with_memory(None);
        (without, with_memory)
    });
    let logs_dir = opts.work_dir.join("trips");
    let mut trips = Vec::new();
    let reps = opts.trips_per_instruction.max(1);
    for rep in 0..reps {
        for (n, ins) in p.instructions.iter().enumerate() {
            let scenario =
                Scenario::of(ins.scenario).map_err(|e| StudyError::Setup(e.to_string()))?;
            // The same sensor-noise seed for every arm of one pair: only the
            // matrix differs between them.
            let seed = opts
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add((index * 10_007 + rep * 101 + n) as u64);
            for &arm in arms {
                let at = Situation::new(Some(scenario.kind), Some(opts.weather));
                let session = match (arm, &sessions) {
                    (Arm::Baseline, _) | (_, None) => None,
                    (Arm::WithoutMemory, Some((without, _))) => Some(without),
                    (Arm::WithMemory, Some((_, with))) => Some(with),
                };
                let decision = match session {
                    None => None,
                    Some(session) => Some(decide(&rt, session, &ins.text, &at)?),
                };
                let matrix = decision.as_ref().map_or_else(
                    || ctx.envelope.ranges().default_matrix(),
                    |d| d.policy.matrix,
                );
                let chosen = decision.as_ref().map(|d| d.policy.style);
                let rider = Rider::new(p, ins.style, config);
                let road = camera.road(&at);
                let driven = drive_once(ctx, &scenario, opts.weather, road, matrix, seed, rider)?;
                let (overall, words, felt) = driven.rider.rate(p, config);
                let ratings = aspect_ratings(&driven.rider, overall, config);
                let takeover = !driven.report.takeovers.is_empty();
                let candump_log = if takeover {
                    let name = format!("{}-{rep}-{n}-{}.log", p.name, arm.name());
                    Some(save_candump(&logs_dir.join(name), &driven.report)?)
                } else {
                    None
                };
                let memory_id = match (session, &decision, arm) {
                    (Some(session), Some(d), Arm::WithMemory) => {
                        let outcome = Outcome {
                            rating: Some(overall),
                            feedback: Some(words.clone()),
                            takeover,
                            metrics: None,
                        };
                        Some(remember(&rt, session, &ins.text, d, &outcome)?)
                    }
                    _ => None,
                };
                trips.push(StudyTrip {
                    passenger: p.name.clone(),
                    instruction: ins.text.clone(),
                    level: ins.level,
                    scenario: scenario.kind,
                    repetition: rep,
                    arm,
                    style_wanted: ins.style,
                    style_chosen: chosen,
                    matrix,
                    takeover,
                    takeover_reason: driven.report.takeovers.first().map(|t| t.reason.clone()),
                    felt,
                    ratings,
                    words,
                    candump_log,
                    memory_id,
                });
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                if let Some(progress) = &opts.progress {
                    progress(d, total);
                }
            }
        }
    }
    Ok(trips)
}

/// A passenger's memory for the study, emptied first: a study starts every
/// passenger with no history.
fn empty_memory(
    rt: &tokio::runtime::Runtime,
    opts: &StudyOptions,
    passenger: &str,
) -> Result<MemoryStore, StudyError> {
    let memory_dir = opts.work_dir.join("memory").join(passenger);
    let _ = std::fs::remove_dir_all(&memory_dir);
    let embedder = HashEmbedder::shipped().map_err(|e| StudyError::Setup(e.to_string()))?;
    rt.block_on(MemoryStore::open(
        &memory_dir.display().to_string(),
        Arc::new(embedder),
    ))
    .map_err(|e| StudyError::Memory(e.to_string()))
}

/// A trip's frames as a candump log (kept for trips that ended in a takeover).
fn save_candump(path: &Path, report: &LiveReport) -> Result<String, StudyError> {
    write_text(path, &(report.candump.join("\n") + "\n"))?;
    Ok(path.display().to_string())
}

fn write_text(path: &Path, text: &str) -> Result<(), StudyError> {
    let fail = |e: std::io::Error| StudyError::Write {
        path: path.display().to_string(),
        why: e.to_string(),
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(fail)?;
    }
    std::fs::write(path, text).map_err(fail)
}

fn rate(trips: &[&StudyTrip]) -> f64 {
    if trips.is_empty() {
        return 0.0;
    }
    100.0 * trips.iter().filter(|t| t.takeover).count() as f64 / trips.len() as f64
}

fn median(mut xs: Vec<f64>) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.sort_by(f64::total_cmp);
    let m = xs.len() / 2;
    if xs.len() % 2 == 1 {
        xs[m]
    } else {
        (xs[m - 1] + xs[m]) / 2.0
    }
}

fn summarise(
    trips: Vec<StudyTrip>,
    policy: &str,
    passengers: usize,
    seed: u64,
    elapsed_s: f64,
) -> StudyReport {
    let system_arm = if trips.iter().any(|t| t.arm == Arm::WithMemory) {
        Arm::WithMemory
    } else {
        Arm::WithoutMemory
    };
    let of = |arm: Arm, level: Option<u8>| -> Vec<&StudyTrip> {
        trips
            .iter()
            .filter(|t| t.arm == arm && level.is_none_or(|l| t.level == l))
            .collect()
    };
    let rates = |level: Option<u8>| {
        let (b, s) = (
            rate(&of(Arm::Baseline, level)),
            rate(&of(system_arm, level)),
        );
        LevelRates {
            baseline: b,
            system: s,
            reduction: (b > 0.0).then(|| 100.0 * (b - s) / b),
            trips: of(Arm::Baseline, level).len(),
        }
    };
    let by_level = (1..=3).map(|l| (l.to_string(), rates(Some(l)))).collect();
    let mut ablation = BTreeMap::new();
    for (name, arm) in [
        ("baseline", Arm::Baseline),
        ("without_memory", Arm::WithoutMemory),
        ("with_memory", Arm::WithMemory),
    ] {
        if trips.iter().any(|t| t.arm == arm) {
            ablation.insert(name.to_string(), rate(&of(arm, None)));
        }
    }
    // Paired by (passenger, instruction, repetition): baseline vs the system.
    let key = |t: &StudyTrip| (t.passenger.clone(), t.instruction.clone(), t.repetition);
    let baseline: BTreeMap<_, &StudyTrip> = of(Arm::Baseline, None)
        .into_iter()
        .map(|t| (key(t), t))
        .collect();
    let pairs: Vec<(&StudyTrip, &StudyTrip)> = of(system_arm, None)
        .into_iter()
        .filter_map(|s| baseline.get(&key(s)).map(|b| (*b, s)))
        .collect();
    let mut ratings = BTreeMap::new();
    if !pairs.is_empty() {
        let aspects: [Aspect; 4] = [
            ("overall", |r| r.overall),
            ("comfort", |r| r.comfort),
            ("safety", |r| r.safety),
            ("efficiency", |r| r.efficiency),
        ];
        for (name, get) in aspects {
            let b: Vec<f64> = pairs
                .iter()
                .map(|(b, _)| f64::from(get(&b.ratings)))
                .collect();
            let s: Vec<f64> = pairs
                .iter()
                .map(|(_, s)| f64::from(get(&s.ratings)))
                .collect();
            ratings.insert(
                name.to_string(),
                MetricTest {
                    baseline_median: median(b.clone()),
                    system_median: median(s.clone()),
                    wilcoxon: wilcoxon_greater(&b, &s),
                },
            );
        }
    }
    StudyReport {
        policy: policy.to_string(),
        passengers,
        seed,
        takeover_rate: TakeoverRates {
            by_level,
            overall: rates(None),
        },
        ablation,
        ratings,
        trips,
        elapsed_s,
    }
}

impl StudyReport {
    /// The paper's reference numbers (assets/eval/paper.toml) beside ours.
    pub fn markdown(&self) -> String {
        let published = super::PaperSettings::shipped().ok().map(|s| s.paper);
        let show = |x: Option<f64>| x.map_or("-".to_string(), |x| x.to_string());
        let paper: Vec<(usize, String, String)> = (1..=3)
            .map(|l| {
                let at = |v: &[f64; 3]| v[l - 1];
                (
                    l,
                    show(
                        published
                            .as_ref()
                            .map(|p| at(&p.takeover_baseline_by_level)),
                    ),
                    show(published.as_ref().map(|p| at(&p.takeover_system_by_level))),
                )
            })
            .collect();
        let mut md = format!(
            "# Simulated-passenger study ({}; {} passengers, {} trips, seed {})\n\n## Takeover rate by directness level\n\n| level | baseline % | system % | reduction % | trips per arm | paper baseline % | paper system % |\n|---|---|---|---|---|---|---|\n",
            self.policy,
            self.passengers,
            self.trips.len(),
            self.seed
        );
        for (level, pb, ps) in paper {
            if let Some(r) = self.takeover_rate.by_level.get(&level.to_string()) {
                md += &format!(
                    "| {level} | {:.2} | {:.2} | {} | {} | {pb} | {ps} |\n",
                    r.baseline,
                    r.system,
                    r.reduction.map_or("-".into(), |x| format!("{x:.1}")),
                    r.trips
                );
            }
        }
        md += "\n## Memory ablation (takeover rate, all trips)\n\n| arm | ours % | paper % |\n|---|---|---|\n";
        let p = published.as_ref();
        for (name, paper) in [
            ("baseline", p.map(|p| p.ablation_baseline)),
            ("without_memory", p.map(|p| p.ablation_without_memory)),
            ("with_memory", p.map(|p| p.ablation_with_memory)),
        ] {
            if let Some(v) = self.ablation.get(name) {
                md += &format!("| {name} | {v:.2} | {} |\n", show(paper));
            }
        }
        if !self.ratings.is_empty() {
            md += "\n## Ratings (1-5), system vs baseline, one-sided Wilcoxon signed-rank\n\n| aspect | baseline median | system median | n (non-zero pairs) | W+ | p |\n|---|---|---|---|---|---|\n";
            for (name, t) in &self.ratings {
                md += &format!(
                    "| {name} | {} | {} | {} | {} | {:.4} |\n",
                    t.baseline_median,
                    t.system_median,
                    t.wilcoxon.n,
                    t.wilcoxon.w_plus.abs(),
                    t.wilcoxon.p_value
                );
            }
        }
        md += &format!("\nRun time: {:.1} s.\n", self.elapsed_s);
        md
    }

    /// `{name: svg}` for the three figures.
    pub fn plots(&self) -> Vec<(&'static str, String)> {
        let mut out = vec![];
        let groups: Vec<BarGroup> = (1..=3)
            .filter_map(|l| {
                self.takeover_rate
                    .by_level
                    .get(&l.to_string())
                    .map(|r| BarGroup {
                        label: format!("level {l}"),
                        values: vec![r.baseline, r.system],
                    })
            })
            .collect();
        out.push((
            "takeover_by_level.svg",
            bar_chart_svg(
                "Takeover rate by directness level",
                "takeover rate, %",
                &["baseline", &self.policy],
                &groups,
                Some(100.0),
            ),
        ));
        let ablation: Vec<BarGroup> = [
            ("baseline", "baseline"),
            ("without_memory", "without memory"),
            ("with_memory", "with memory"),
        ]
        .iter()
        .filter_map(|(k, label)| {
            self.ablation.get(*k).map(|v| BarGroup {
                label: label.to_string(),
                values: vec![*v],
            })
        })
        .collect();
        out.push((
            "memory_ablation.svg",
            bar_chart_svg(
                "Memory ablation",
                "takeover rate, %",
                &["takeover rate"],
                &ablation,
                Some(100.0),
            ),
        ));
        let ratings: Vec<BarGroup> = self
            .ratings
            .iter()
            .map(|(k, t)| BarGroup {
                label: k.clone(),
                values: vec![t.baseline_median, t.system_median],
            })
            .collect();
        out.push((
            "ratings.svg",
            bar_chart_svg(
                "Median ratings",
                "rating (1-5)",
                &["baseline", &self.policy],
                &ratings,
                Some(5.0),
            ),
        ));
        out
    }

    /// results.json, table.md and the plots into `dir`.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, StudyError> {
        let mut written = vec![];
        let json = serde_json::to_string_pretty(self).map_err(|e| StudyError::Write {
            path: dir.display().to_string(),
            why: e.to_string(),
        })?;
        for (name, text) in [("results.json", json), ("table.md", self.markdown())]
            .into_iter()
            .chain(self.plots())
        {
            let path = dir.join(name);
            write_text(&path, &text)?;
            written.push(path);
        }
        Ok(written)
    }
}
