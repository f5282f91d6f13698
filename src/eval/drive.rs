//! `eval drive`: every scenario × weather × instruction driven closed-loop with
//! the baseline matrix and with the policy under test, scored like the paper's
//! Table 1.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use super::{
    Instruction, Metric, ScoreWeights, TripMetrics, command_alignment, driving_score,
    more_conservative, style_hit, trip_metrics,
};
use crate::control::RoadEstimate;
use crate::copilot::{AppContext, Camera, Situation};
use crate::domain::{ScenarioKind, UnknownScenario};
use crate::policy::{ActionMatrix, Envelope, Style};
use crate::sim::{Scenario, ScenarioError, TripEnd, TripSetup, Weather, run_trip};

/// What a policy proposes for one (instruction, scenario, weather).
#[derive(Debug, Clone)]
pub struct Decided {
    pub matrix: ActionMatrix,
    pub latency: Option<Duration>,
    /// Where a model's time went (prompt, prefill, decode, parse), when it says.
    pub stages: Option<serde_json::Value>,
    /// How many parameters the safety envelope had to adjust.
    pub clamps: usize,
    /// Why the policy's own model did not decide, when it did not (a
    /// language model's built-in fallback, or a failure that left the
    /// matrix in force).
    pub fallback: Option<String>,
}

/// Anything that turns an instruction and a context into a matrix. The
/// matrix returned has passed the safety envelope (a `ModelPolicy` decides
/// through `policy::decide`; a `FixedPolicy` is checked when it is made).
pub trait DrivePolicy: Sync {
    fn name(&self) -> String;
    fn decide(
        &self,
        instruction: Option<&Instruction>,
        scenario: ScenarioKind,
        weather: Weather,
    ) -> Decided;
}

/// A fixed matrix, whatever is said: the baseline system, or a matrix given on the command line.
pub struct FixedPolicy {
    name: String,
    matrix: ActionMatrix,
    clamps: usize,
}

impl FixedPolicy {
    /// `matrix` as the envelope lets it drive (starting from the baseline).
    pub fn new(name: &str, matrix: ActionMatrix, envelope: &Envelope) -> FixedPolicy {
        let checked = envelope.apply(&envelope.ranges().default_matrix(), &matrix);
        FixedPolicy {
            name: name.to_string(),
            matrix: checked.matrix,
            clamps: checked.clamps.len(),
        }
    }
}

impl DrivePolicy for FixedPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn decide(&self, _: Option<&Instruction>, _: ScenarioKind, _: Weather) -> Decided {
        Decided {
            matrix: self.matrix,
            latency: None,
            stages: None,
            clamps: self.clamps,
            fallback: None,
        }
    }
}

/// The application's context plus the scoring weights: everything `eval
/// drive` reads from `assets/`, loaded once. Derefs to the `AppContext`, so
/// `ctx.envelope` and `ctx.scenarios` read as before.
pub struct DriveContext {
    pub app: AppContext,
    pub weights: ScoreWeights,
}

impl DriveContext {
    pub fn shipped() -> Result<DriveContext, ScenarioError> {
        Ok(DriveContext {
            app: AppContext::shipped()?,
            weights: ScoreWeights::shipped()?,
        })
    }

    /// One simulated trip of `scenario` in `weather` with this context's
    /// car, controller and weather effects.
    pub fn trip_setup<'a>(
        &'a self,
        scenario: &'a Scenario,
        weather: Weather,
        road: RoadEstimate,
        matrix: ActionMatrix,
        seed: u64,
    ) -> TripSetup<'a> {
        TripSetup {
            road,
            scenario,
            weather,
            effects: self.weather.get(weather),
            matrix,
            vehicle: &self.vehicle,
            controller: &self.controller,
            seed,
            steering: Some(self.safety.steering(&self.vehicle.chassis())),
        }
    }
}

/// `f` over every item on up to `threads` workers, each taking the next
/// item when it is free (trips differ in length); the results in the items'
/// order. A worker's panic is the caller's, as `std::thread::scope` makes it.
pub fn map_on_threads<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(usize, &T) -> R + Sync,
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let done = Mutex::new(Vec::with_capacity(items.len()));
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, items.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let r = f(i, item);
                    done.lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .push((i, r));
                }
            });
        }
    });
    let mut done = done
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, r)| r).collect()
}

impl std::ops::Deref for DriveContext {
    type Target = AppContext;
    fn deref(&self) -> &AppContext {
        &self.app
    }
}

#[derive(Debug, Clone)]
pub struct DriveOptions {
    /// Scenario names; empty = all three.
    pub scenarios: Vec<ScenarioKind>,
    /// Weathers; empty = all five.
    pub weathers: Vec<Weather>,
    /// Instructions; empty = one trip per scenario × weather without one.
    pub instructions: Vec<Instruction>,
    pub seed: u64,
    pub threads: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct TripRecord {
    pub scenario: ScenarioKind,
    pub weather: Weather,
    pub policy: String,
    pub instruction: Option<String>,
    pub level: Option<u8>,
    pub expected_style: Option<Style>,
    pub matrix: ActionMatrix,
    pub clamps: usize,
    pub metrics: TripMetrics,
    pub driving_score: f64,
    pub command_alignment: Option<f64>,
    pub style_hit: Option<bool>,
    /// Where a language model's decision time went (prompt, prefill, decode, parse).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stages_ms: Option<serde_json::Value>,
    /// Why the policy's own model did not decide this trip's matrix, when it did not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TableRow {
    pub scenario: ScenarioKind,
    pub policy: String,
    /// Set when the row is one weather only (the per-weather table).
    pub weather: Option<Weather>,
    pub trips: usize,
    pub completed_rate: f64,
    pub driving_score: f64,
    pub command_alignment: Option<f64>,
    pub style_hit_rate: Option<f64>,
    pub scenario_alignment: Option<f64>,
    pub metrics: BTreeMap<&'static str, Option<f64>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DriveReport {
    pub policy: String,
    pub seed: u64,
    pub elapsed_s: f64,
    pub rows: Vec<TableRow>,
    pub by_weather: Vec<TableRow>,
    pub trips: Vec<TripRecord>,
    /// Trips of the policy whose matrix a fallback decided.
    pub fallbacks: usize,
}

type TripKey = (usize, Weather, [u64; 6]);

fn key(scenario: usize, weather: Weather, m: &ActionMatrix) -> TripKey {
    (
        scenario,
        weather,
        [m.kp, m.ki, m.kd, m.w_lat, m.w_heading, m.w_steer].map(f64::to_bits),
    )
}

fn trip_seed(base: u64, scenario: ScenarioKind, weather: Weather) -> u64 {
    // FNV-1a over the names: the same seed for baseline and policy trips in one
    // context (common random numbers), different across contexts.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ base;
    for b in scenario.name().bytes().chain(weather.name().bytes()) {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

struct Job<'a> {
    scenario: usize,
    weather: Weather,
    instruction: Option<&'a Instruction>,
    policy: Decided,
}

pub fn run_drive(
    ctx: &DriveContext,
    policy: &dyn DrivePolicy,
    opts: &DriveOptions,
) -> Result<DriveReport, ScenarioError> {
    let started = Instant::now();
    let scenario_idx: Vec<usize> = if opts.scenarios.is_empty() {
        (0..ctx.scenarios.len()).collect()
    } else {
        opts.scenarios
            .iter()
            .map(|n| {
                ctx.scenarios
                    .iter()
                    .position(|s| s.kind == *n)
                    .ok_or_else(|| ScenarioError::Unknown(UnknownScenario(n.to_string())))
            })
            .collect::<Result<_, _>>()?
    };
    let weathers: Vec<Weather> = if opts.weathers.is_empty() {
        Weather::ALL.to_vec()
    } else {
        opts.weathers.clone()
    };
    let baseline = ctx.envelope.ranges().default_matrix();
    let policy_name = policy.name();
    let is_baseline = policy_name == "baseline";

    // Decide every matrix first (cheap), then drive each distinct trip once.
    let mut jobs = Vec::new();
    for &si in &scenario_idx {
        let sc = &ctx.scenarios[si];
        for &w in &weathers {
            let instructions: Vec<Option<&Instruction>> = if opts.instructions.is_empty() {
                vec![None]
            } else {
                opts.instructions
                    .iter()
                    .filter(|i| i.scenario == sc.kind && i.weather.is_none_or(|iw| iw == w))
                    .map(Some)
                    .collect()
            };
            for ins in instructions {
                let d = policy.decide(ins, sc.kind, w);
                jobs.push(Job {
                    scenario: si,
                    weather: w,
                    instruction: ins,
                    policy: d,
                });
            }
        }
    }
    let mut distinct: Vec<TripKey> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for j in &jobs {
        for m in [baseline, j.policy.matrix] {
            let k = key(j.scenario, j.weather, &m);
            if seen.insert(k) {
                distinct.push(k);
            }
        }
    }
    let logs = drive_all(ctx, &distinct, opts);

    let mut trips = Vec::new();
    for j in &jobs {
        let base_metrics = trip_metrics(&logs[&key(j.scenario, j.weather, &baseline)], None);
        let record = |name: &str, m: ActionMatrix, decided: Option<&Decided>| {
            let log = &logs[&key(j.scenario, j.weather, &m)];
            trip_record(ctx, j, name, log, decided, &base_metrics)
        };
        trips.push(record("baseline", baseline, None));
        if !is_baseline {
            trips.push(record(&policy_name, j.policy.matrix, Some(&j.policy)));
        }
    }

    let mut policies = vec!["baseline".to_string()];
    if !is_baseline {
        policies.push(policy_name.clone());
    }
    let mut rows = Vec::new();
    let mut by_weather = Vec::new();
    for &si in &scenario_idx {
        let sc = &ctx.scenarios[si];
        for p in &policies {
            let of: Vec<&TripRecord> = trips
                .iter()
                .filter(|t| t.scenario == sc.kind && &t.policy == p)
                .collect();
            let fixed = |_: Option<&Instruction>, _: Weather| baseline;
            let sa = if p == "baseline" {
                scenario_alignment(ctx, &opts.instructions, sc.kind, &weathers, &fixed)
            } else {
                let ask =
                    |ins: Option<&Instruction>, w: Weather| policy.decide(ins, sc.kind, w).matrix;
                scenario_alignment(ctx, &opts.instructions, sc.kind, &weathers, &ask)
            };
            rows.push(aggregate(sc.kind, p, None, &of, sa));
            for &w in &weathers {
                let ow: Vec<&TripRecord> = of.iter().copied().filter(|t| t.weather == w).collect();
                by_weather.push(aggregate(sc.kind, p, Some(w), &ow, None));
            }
        }
    }
    let fallbacks = trips.iter().filter(|t| t.fallback.is_some()).count();
    Ok(DriveReport {
        policy: policy_name,
        seed: opts.seed,
        elapsed_s: started.elapsed().as_secs_f64(),
        rows,
        by_weather,
        trips,
        fallbacks,
    })
}

/// One trip of `job` as the report lists it; `decided` is the policy's
/// decision (None: the baseline matrix).
fn trip_record(
    ctx: &DriveContext,
    job: &Job<'_>,
    name: &str,
    log: &crate::sim::TripLog,
    decided: Option<&Decided>,
    base_metrics: &TripMetrics,
) -> TripRecord {
    let sc = &ctx.scenarios[job.scenario];
    let m = log.matrix;
    let metrics = trip_metrics(log, decided.and_then(|d| d.latency));
    let ranges = ctx.envelope.ranges();
    let (ca, hit) = match job.instruction {
        Some(ins) => (
            Some(command_alignment(
                ranges,
                &ctx.weights,
                &m,
                ins.style,
                Some(sc.kind),
            )),
            Some(style_hit(ranges, &m, ins.style, Some(sc.kind))),
        ),
        None => (None, None),
    };
    TripRecord {
        scenario: sc.kind,
        weather: job.weather,
        policy: name.to_string(),
        instruction: job.instruction.map(|i| i.text.clone()),
        level: job.instruction.map(|i| i.level),
        expected_style: job.instruction.map(|i| i.style),
        matrix: m,
        clamps: decided.map_or(0, |d| d.clamps),
        metrics,
        driving_score: driving_score(&ctx.weights, sc.kind, &metrics, base_metrics),
        command_alignment: ca,
        style_hit: hit,
        stages_ms: decided.and_then(|d| d.stages.clone()),
        fallback: decided.and_then(|d| d.fallback.clone()),
    }
}

fn drive_all(
    ctx: &DriveContext,
    keys: &[TripKey],
    opts: &DriveOptions,
) -> HashMap<TripKey, crate::sim::TripLog> {
    // Every car, baseline or policy, plans with what its camera shows: one
    // reading per scenario × weather, shared by all its trips.
    let camera = Camera::simulated();
    let contexts: std::collections::BTreeSet<(usize, Weather)> =
        keys.iter().map(|&(si, w, _)| (si, w)).collect();
    let roads: HashMap<(usize, Weather), RoadEstimate> = contexts
        .into_iter()
        .map(|(si, w)| {
            let at = Situation::new(Some(ctx.scenarios[si].kind), Some(w));
            ((si, w), camera.road(&at))
        })
        .collect();
    let logs = map_on_threads(keys, opts.threads, |_, &(si, w, bits)| {
        let sc = &ctx.scenarios[si];
        let m = bits.map(f64::from_bits);
        let matrix = ActionMatrix::from_fn(|p| m[p as usize]);
        run_trip(&ctx.trip_setup(
            sc,
            w,
            roads[&(si, w)],
            matrix,
            trip_seed(opts.seed, sc.kind, w),
        ))
    });
    keys.iter().copied().zip(logs).collect()
}

/// Share of (command, adverse weather) pairs whose matrix is more conservative
/// than the same command's matrix in sunny weather.
fn scenario_alignment(
    ctx: &DriveContext,
    instructions: &[Instruction],
    scenario: ScenarioKind,
    weathers: &[Weather],
    decide: &dyn Fn(Option<&Instruction>, Weather) -> ActionMatrix,
) -> Option<f64> {
    let adverse: Vec<Weather> = weathers
        .iter()
        .copied()
        .filter(|w| w.is_adverse())
        .collect();
    if adverse.is_empty() {
        return None;
    }
    let commands: Vec<Option<&Instruction>> = if instructions.is_empty() {
        vec![None]
    } else {
        instructions
            .iter()
            .filter(|i| i.scenario == scenario)
            .map(Some)
            .collect()
    };
    let (mut hits, mut pairs) = (0usize, 0usize);
    for c in commands {
        let sunny = decide(c, Weather::Sunny);
        for &w in &adverse {
            pairs += 1;
            if more_conservative(
                ctx.envelope.ranges(),
                &decide(c, w),
                &sunny,
                ctx.weights.conservative_margin,
            ) {
                hits += 1;
            }
        }
    }
    (pairs > 0).then(|| 100.0 * hits as f64 / pairs as f64)
}

fn mean(xs: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = xs.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

fn aggregate(
    scenario: ScenarioKind,
    policy: &str,
    weather: Option<Weather>,
    trips: &[&TripRecord],
    sa: Option<f64>,
) -> TableRow {
    let metrics = Metric::ALL
        .iter()
        .map(|&m| {
            (
                m.name(),
                mean(trips.iter().filter_map(|t| t.metrics.get(m))),
            )
        })
        .collect();
    TableRow {
        scenario,
        policy: policy.to_string(),
        weather,
        trips: trips.len(),
        completed_rate: mean(trips.iter().map(|t| {
            if t.metrics.end == TripEnd::Completed {
                100.0
            } else {
                0.0
            }
        }))
        .unwrap_or(0.0),
        driving_score: mean(trips.iter().map(|t| t.driving_score)).unwrap_or(0.0),
        command_alignment: mean(trips.iter().filter_map(|t| t.command_alignment)),
        style_hit_rate: mean(
            trips
                .iter()
                .filter_map(|t| t.style_hit.map(|h| if h { 100.0 } else { 0.0 })),
        ),
        scenario_alignment: sa,
        metrics,
    }
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".to_string(), |x| format!("{x:.digits$}"))
}

impl DriveReport {
    /// The table laid out like the paper's Table 1 (Markdown), then the
    /// same per weather.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let head = |s: &mut String, first: &str| {
            let _ = write!(
                s,
                "| {first} | policy | trips | done % | S | cmd.align | style hit % | scen.align % |"
            );
            for m in Metric::ALL {
                let _ = write!(s, " {} |", m.header());
            }
            s.push('\n');
            s.push_str("|---|---|--:|--:|--:|--:|--:|--:|");
            for _ in Metric::ALL {
                s.push_str("--:|");
            }
            s.push('\n');
        };
        let line = |s: &mut String, first: String, r: &TableRow| {
            let _ = write!(
                s,
                "| {first} | {} | {} | {:.0} | {:.1} | {} | {} | {} |",
                r.policy,
                r.trips,
                r.completed_rate,
                r.driving_score,
                cell(r.command_alignment, 1),
                cell(r.style_hit_rate, 0),
                cell(r.scenario_alignment, 0)
            );
            for m in Metric::ALL {
                let digits = match m {
                    Metric::SvY => 4,
                    Metric::Latency => 2,
                    _ => 3,
                };
                let _ = write!(
                    s,
                    " {} |",
                    cell(r.metrics.get(m.name()).copied().flatten(), digits)
                );
            }
            s.push('\n');
        };
        let _ = writeln!(
            s,
            "## Closed-loop evaluation — policy `{}` (seed {})\n",
            self.policy, self.seed
        );
        let own = self
            .trips
            .iter()
            .filter(|t| t.policy == self.policy)
            .count();
        let _ = writeln!(
            s,
            "Matrices decided by the policy's own model: {} of {own} trips; by a fallback: {}.\n",
            own - self.fallbacks.min(own),
            self.fallbacks
        );
        head(&mut s, "scenario");
        for r in &self.rows {
            line(&mut s, r.scenario.to_string(), r);
        }
        let _ = writeln!(s, "\n### By weather\n");
        head(&mut s, "scenario / weather");
        for r in &self.by_weather {
            let w = r.weather.map_or("", |w| w.name());
            line(&mut s, format!("{} / {w}", r.scenario), r);
        }
        s
    }

    /// One line per trip.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "scenario,weather,policy,level,expected_style,instruction,kp,ki,kd,w_lat,w_heading,w_steer,clamps,end,driving_score,command_alignment,style_hit",
        );
        for m in Metric::ALL {
            let _ = write!(s, ",{}", m.name());
        }
        s.push('\n');
        let quote = |t: &str| format!("\"{}\"", t.replace('"', "\"\""));
        for t in &self.trips {
            let m = &t.matrix;
            let _ = write!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{:?},{:.3},{},{}",
                t.scenario,
                t.weather,
                quote(&t.policy),
                t.level.map(|l| l.to_string()).unwrap_or_default(),
                t.expected_style.map(|s| s.to_string()).unwrap_or_default(),
                quote(t.instruction.as_deref().unwrap_or("")),
                m.kp,
                m.ki,
                m.kd,
                m.w_lat,
                m.w_heading,
                m.w_steer,
                t.clamps,
                t.metrics.end,
                t.driving_score,
                t.command_alignment
                    .map(|v| format!("{v:.2}"))
                    .unwrap_or_default(),
                t.style_hit.map(|v| v.to_string()).unwrap_or_default(),
            );
            for mm in Metric::ALL {
                let _ = write!(
                    s,
                    ",{}",
                    t.metrics
                        .get(mm)
                        .map(|v| format!("{v:.6}"))
                        .unwrap_or_default()
                );
            }
            s.push('\n');
        }
        s
    }
}
