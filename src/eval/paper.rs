//! `eval paper`: the paper's tables in one report — Table 1 (driving score,
//! command and scenario alignment), the latency table, the takeover table by
//! directness, the memory ablation and the ratings' Wilcoxon tests — each of
//! our numbers over several seeds beside the published one
//! (assets/eval/paper.toml), with SVG figures. The runs themselves are the
//! other experiments' (`run_drive`, `run_alignment`, `run_study`); this module
//! gathers them into one report.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::plot::{BarGroup, Line, Panel, bar_chart_svg, panel_grid_svg};
use super::{DriveReport, StudyReport};
use crate::assets::{self, AssetError};
use crate::domain::{ScenarioKind, percentile};
use crate::sim::TripLog;

/// assets/eval/paper.toml.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperSettings {
    pub paper: PaperNumbers,
    pub full: RunSize,
    pub quick: RunSize,
    /// The traced request per scenario name.
    pub trace: BTreeMap<String, String>,
}

/// The numbers published in the paper that the report sets ours beside.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperNumbers {
    pub takeover_baseline_by_level: [f64; 3],
    pub takeover_system_by_level: [f64; 3],
    pub ablation_baseline: f64,
    pub ablation_without_memory: f64,
    pub ablation_with_memory: f64,
    pub scenario_alignment_model: [f64; 2],
    pub scenario_alignment_gpt4o: [f64; 2],
}

/// How much of each experiment a run drives.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSize {
    pub seeds: u64,
    pub instructions: String,
    /// The first this many instructions of each scenario (None: all).
    #[serde(default)]
    pub instructions_per_scenario: Option<usize>,
    /// Table 1 drives every this-many-th of those instructions (None: all);
    /// the alignment and latency tables read them all.
    #[serde(default)]
    pub table1_every: Option<usize>,
    pub latency_decisions: usize,
    pub study_trips_per_instruction: usize,
    /// The first this many passengers by file name (None: all).
    #[serde(default)]
    pub study_passengers: Option<usize>,
}

impl PaperSettings {
    pub fn shipped() -> Result<PaperSettings, AssetError> {
        assets::parse_toml(assets::PAPER)
    }
}

/// A figure over seeds: the mean, the sample standard deviation and the range.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Spread {
    pub mean: f64,
    pub sd: f64,
    pub min: f64,
    pub max: f64,
    pub n: usize,
}

impl Spread {
    /// None when there is nothing to summarise (no finite value).
    pub fn of(values: &[f64]) -> Option<Spread> {
        let xs: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if xs.is_empty() {
            return None;
        }
        let n = xs.len();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Some(Spread {
            mean,
            sd,
            min: xs.iter().copied().fold(f64::INFINITY, f64::min),
            max: xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            n,
        })
    }

    /// Whether `value` lies within the range the seeds gave: a difference
    /// to it is then not told apart from the noise of these seeds.
    pub fn covers(&self, value: f64) -> bool {
        value >= self.min - 1e-9 && value <= self.max + 1e-9
    }

    /// Whether the two ranges overlap (the same test between two arms).
    pub fn overlaps(&self, other: &Spread) -> bool {
        self.min <= other.max + 1e-9 && other.min <= self.max + 1e-9
    }

    fn show(&self, digits: usize) -> String {
        if self.n > 1 {
            format!(
                "{:.d$} ± {:.d$} [{:.d$}, {:.d$}]",
                self.mean,
                self.sd,
                self.min,
                self.max,
                d = digits
            )
        } else {
            format!("{:.d$}", self.mean, d = digits)
        }
    }
}

fn show(s: &Option<Spread>, digits: usize) -> String {
    s.as_ref().map_or("-".into(), |s| s.show(digits))
}

/// Our mean minus the paper's number, signed, for the report's last column.
fn versus_paper(ours: &Option<Spread>, paper: f64) -> String {
    ours.map_or("-".into(), |s| format!("{:+.1}", s.mean - paper))
}

/// Where and when the report was measured.
#[derive(Debug, Clone, Serialize)]
pub struct Provenance {
    pub commit: String,
    pub machine: String,
    pub date_utc: String,
    pub quick: bool,
    pub seeds: Vec<u64>,
    pub instructions: String,
    pub instructions_used: usize,
    /// How many of them Table 1 drove (assets/eval/paper.toml's table1_every).
    pub instructions_driven: usize,
    pub elapsed_s: f64,
}

/// Table 1: one scenario, one policy, over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct Table1Row {
    pub scenario: ScenarioKind,
    pub policy: String,
    pub trips_per_seed: usize,
    pub driving_score: Option<Spread>,
    pub command_alignment: Option<Spread>,
    pub style_hit: Option<Spread>,
    pub scenario_alignment: Option<Spread>,
    pub completed: Option<Spread>,
}

/// Table 1 from one `eval drive` report per seed.
pub fn table1(reports: &[DriveReport]) -> Vec<Table1Row> {
    let Some(first) = reports.first() else {
        return vec![];
    };
    first
        .rows
        .iter()
        .map(|row| {
            let same: Vec<_> = reports
                .iter()
                .filter_map(|r| {
                    r.rows
                        .iter()
                        .find(|x| x.scenario == row.scenario && x.policy == row.policy)
                })
                .collect();
            let of = |f: &dyn Fn(&super::TableRow) -> Option<f64>| {
                Spread::of(&same.iter().filter_map(|r| f(r)).collect::<Vec<_>>())
            };
            Table1Row {
                scenario: row.scenario,
                policy: row.policy.clone(),
                trips_per_seed: row.trips,
                driving_score: of(&|r| Some(r.driving_score)),
                command_alignment: of(&|r| r.command_alignment),
                style_hit: of(&|r| r.style_hit_rate),
                scenario_alignment: of(&|r| r.scenario_alignment),
                completed: of(&|r| Some(r.completed_rate)),
            }
        })
        .collect()
}

/// One policy's alignment on one instruction set (deterministic: no seed).
#[derive(Debug, Clone, Serialize)]
pub struct AlignmentRow {
    pub policy: String,
    pub set: String,
    pub n: usize,
    pub command_alignment: f64,
    pub style_hit_by_level: BTreeMap<String, f64>,
    pub style_hit: f64,
    pub fallbacks: usize,
}

/// One backend's decision time, and where it went when the backend says.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyRow {
    pub backend: String,
    pub decisions: usize,
    pub fallbacks: usize,
    pub p50_ms: Option<f64>,
    pub p95_ms: Option<f64>,
    pub max_ms: Option<f64>,
    /// Median milliseconds per stage (the language model's prompt, prefill,
    /// decode and parse), empty when the backend does not report stages.
    pub stages_ms: BTreeMap<String, f64>,
    /// Why the backend was not timed (no model file, `--quick`).
    pub skipped: Option<String>,
}

impl LatencyRow {
    /// From per-decision times (ms) and each decision's stage report.
    pub fn measured(
        backend: &str,
        times_ms: &[f64],
        stages: &[serde_json::Value],
        fallbacks: usize,
    ) -> LatencyRow {
        let mut by_stage: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for s in stages {
            if let Some(obj) = s.as_object() {
                for (k, v) in obj {
                    if let Some(x) = v.as_f64() {
                        by_stage.entry(k.clone()).or_default().push(x);
                    }
                }
            }
        }
        LatencyRow {
            backend: backend.to_string(),
            decisions: times_ms.len(),
            fallbacks,
            p50_ms: percentile(times_ms, 0.5),
            p95_ms: percentile(times_ms, 0.95),
            max_ms: times_ms.iter().copied().reduce(f64::max),
            stages_ms: by_stage
                .into_iter()
                .filter_map(|(k, v)| percentile(&v, 0.5).map(|m| (k, m)))
                .collect(),
            skipped: None,
        }
    }

    pub fn skipped(backend: &str, why: &str) -> LatencyRow {
        LatencyRow {
            backend: backend.to_string(),
            decisions: 0,
            fallbacks: 0,
            p50_ms: None,
            p95_ms: None,
            max_ms: None,
            stages_ms: BTreeMap::new(),
            skipped: Some(why.to_string()),
        }
    }
}

/// The takeover rate of one directness level, over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct TakeoverRow {
    pub level: u8,
    pub baseline: Option<Spread>,
    pub system: Option<Spread>,
    pub paper_baseline: f64,
    pub paper_system: f64,
    /// Whether the system's range and the baseline's overlap.
    pub arms_overlap: Option<bool>,
}

/// One arm of the memory ablation, over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct AblationRow {
    pub arm: String,
    pub ours: Option<Spread>,
    pub paper: f64,
}

/// One aspect's ratings, system against baseline, over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct RatingRow {
    pub aspect: String,
    pub baseline_median: Option<Spread>,
    pub system_median: Option<Spread>,
    pub p_value: Option<Spread>,
    /// Seeds whose one-sided Wilcoxon test gave p < 0.05.
    pub significant_seeds: usize,
    pub seeds: usize,
}

/// The study's tables from one `eval study` report per seed.
pub fn study_tables(
    reports: &[StudyReport],
    paper: &PaperNumbers,
) -> (Vec<TakeoverRow>, Vec<AblationRow>, Vec<RatingRow>) {
    let takeover = (1..=3u8)
        .map(|level| {
            let rates: Vec<_> = reports
                .iter()
                .filter_map(|r| r.takeover_rate.by_level.get(&level.to_string()))
                .collect();
            let baseline = Spread::of(&rates.iter().map(|r| r.baseline).collect::<Vec<_>>());
            let system = Spread::of(&rates.iter().map(|r| r.system).collect::<Vec<_>>());
            TakeoverRow {
                level,
                arms_overlap: baseline.zip(system).map(|(b, s)| b.overlaps(&s)),
                baseline,
                system,
                paper_baseline: paper.takeover_baseline_by_level[level as usize - 1],
                paper_system: paper.takeover_system_by_level[level as usize - 1],
            }
        })
        .collect();
    let ablation = [
        ("baseline", paper.ablation_baseline),
        ("without_memory", paper.ablation_without_memory),
        ("with_memory", paper.ablation_with_memory),
    ]
    .into_iter()
    .map(|(arm, p)| AblationRow {
        arm: arm.to_string(),
        ours: Spread::of(
            &reports
                .iter()
                .filter_map(|r| r.ablation.get(arm).copied())
                .collect::<Vec<_>>(),
        ),
        paper: p,
    })
    .collect();
    let aspects: Vec<String> = reports
        .first()
        .map_or(vec![], |r| r.ratings.keys().cloned().collect());
    let ratings = aspects
        .into_iter()
        .map(|aspect| {
            let tests: Vec<_> = reports
                .iter()
                .filter_map(|r| r.ratings.get(&aspect))
                .collect();
            let of = |f: &dyn Fn(&super::MetricTest) -> f64| {
                Spread::of(&tests.iter().map(|t| f(t)).collect::<Vec<_>>())
            };
            RatingRow {
                baseline_median: of(&|t| t.baseline_median),
                system_median: of(&|t| t.system_median),
                p_value: of(&|t| t.wilcoxon.p_value),
                significant_seeds: tests.iter().filter(|t| t.wilcoxon.p_value < 0.05).count(),
                seeds: tests.len(),
                aspect,
            }
        })
        .collect();
    (takeover, ablation, ratings)
}

/// Our vehicle model against CommonRoad's single-track model on one
/// manoeuvre (scripts/commonroad_compare.py's answer).
#[derive(Debug, Clone, Serialize)]
pub struct FidelityRow {
    pub manoeuvre: String,
    pub equal_axle_stiffness: bool,
    pub peak_ay_difference_pct: f64,
    pub peak_yaw_rate_difference_pct: f64,
    pub rms_ay_difference_pct_of_peak: f64,
    pub end_position_difference_m: f64,
}

impl FidelityRow {
    /// From the comparison script's JSON; None when a field is missing.
    pub fn from_comparison(v: &serde_json::Value) -> Option<FidelityRow> {
        let num = |path: &[&str]| {
            let mut x = v;
            for p in path {
                x = x.get(p)?;
            }
            x.as_f64()
        };
        let dx = num(&["end", "ours", "x"])? - num(&["end", "commonroad", "x"])?;
        let dy = num(&["end", "ours", "y"])? - num(&["end", "commonroad", "y"])?;
        Some(FidelityRow {
            manoeuvre: v.get("manoeuvre")?.as_str()?.to_string(),
            equal_axle_stiffness: v.get("equal_axle_stiffness")?.as_bool()?,
            peak_ay_difference_pct: num(&["peak_ay", "difference_pct"])?,
            peak_yaw_rate_difference_pct: num(&["peak_yaw_rate", "difference_pct"])?,
            rms_ay_difference_pct_of_peak: num(&["rms_ay_difference_pct_of_peak"])?,
            end_position_difference_m: dx.hypot(dy),
        })
    }
}

/// Everything `eval paper` measured.
#[derive(Debug, Clone, Serialize)]
pub struct PaperReport {
    pub provenance: Provenance,
    pub paper: PaperNumbers,
    pub table1: Vec<Table1Row>,
    pub alignment: Vec<AlignmentRow>,
    pub latency: Vec<LatencyRow>,
    pub takeover: Vec<TakeoverRow>,
    pub ablation: Vec<AblationRow>,
    pub ratings: Vec<RatingRow>,
    pub fidelity: Vec<FidelityRow>,
    /// Why the fidelity comparison did not run, when it did not.
    pub fidelity_skipped: Option<String>,
    /// The SVG files written beside the report (names relative to it).
    pub figures: Vec<String>,
}

impl PaperReport {
    pub fn markdown(&self) -> String {
        let p = &self.provenance;
        let mut md = String::new();
        let _ = writeln!(
            md,
            "# drivetune beside the paper (Cui et al., CVPR 2025)\n\nMeasured at commit `{}` on {}, {} UTC{}; seeds {:?}; instructions: `{}` ({} read, {} of them driven for Table 1); {:.0} s in all.\nEach stochastic figure is the mean ± sample standard deviation [lowest, highest] over the seeds.\n",
            p.commit,
            p.machine,
            p.date_utc,
            if p.quick {
                " (--quick: a CI-sized subset, not the paper's numbers)"
            } else {
                ""
            },
            p.seeds,
            p.instructions,
            p.instructions_used,
            p.instructions_driven,
            p.elapsed_s
        );
        md += "## Table 1: driving score, command and scenario alignment\n\nDriving score S: the baseline matrix scores 100 in every context. The paper does not publish its score weights (ours: assets/eval/weights.toml), so S is ours alone; the paper's scenario alignment is 60.9–71.9 % for its on-board model.\n\n| scenario | policy | trips per seed | S | S differs from 100 beyond the seeds' range | command alignment | style hit % | scenario alignment % | paper scenario alignment % |\n|---|---|--:|--:|---|--:|--:|--:|--:|\n";
        for r in &self.table1 {
            let beyond = match (&r.driving_score, r.policy.as_str()) {
                (_, "baseline") => "-".to_string(),
                (Some(s), _) => if s.covers(100.0) { "no" } else { "yes" }.to_string(),
                (None, _) => "-".to_string(),
            };
            let paper_sa = if r.policy == "baseline" {
                "-".to_string()
            } else {
                format!(
                    "{}–{}",
                    self.paper.scenario_alignment_model[0], self.paper.scenario_alignment_model[1]
                )
            };
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {beyond} | {} | {} | {} | {paper_sa} |",
                r.scenario.name(),
                r.policy,
                r.trips_per_seed,
                show(&r.driving_score, 1),
                show(&r.command_alignment, 1),
                show(&r.style_hit, 1),
                show(&r.scenario_alignment, 1),
            );
        }
        md += "\n## Command alignment and style hit by directness level\n\n| policy | set | n | command alignment | style hit % level 1 / 2 / 3 | all | decided by a fallback |\n|---|---|--:|--:|--:|--:|--:|\n";
        for r in &self.alignment {
            let levels: Vec<String> = r
                .style_hit_by_level
                .values()
                .map(|v| format!("{v:.1}"))
                .collect();
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:.1} | {} | {:.1} | {} |",
                r.policy,
                r.set,
                r.n,
                r.command_alignment,
                levels.join(" / "),
                r.style_hit,
                r.fallbacks
            );
        }
        md += "\n## Latency per decision\n\n| backend | decisions | p50 ms | p95 ms | max ms | by a fallback | median ms per stage |\n|---|--:|--:|--:|--:|--:|---|\n";
        for r in &self.latency {
            let f = |x: Option<f64>| x.map_or("-".into(), |x| format!("{x:.2}"));
            let stages = match &r.skipped {
                Some(why) => format!("not measured: {why}"),
                None if r.stages_ms.is_empty() => "not reported by this backend".into(),
                None => r
                    .stages_ms
                    .iter()
                    .map(|(k, v)| format!("{k} {v:.1}"))
                    .collect::<Vec<_>>()
                    .join(", "),
            };
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {stages} |",
                r.backend,
                r.decisions,
                f(r.p50_ms),
                f(r.p95_ms),
                f(r.max_ms),
                r.fallbacks
            );
        }
        md += "\n## Takeover rate by directness level (simulated passengers)\n\n| level | baseline % | system % | arms' ranges overlap | paper baseline % | paper system % | ours − paper (system) |\n|---|--:|--:|---|--:|--:|--:|\n";
        for r in &self.takeover {
            let overlap = r.arms_overlap.map_or("-", |o| if o { "yes" } else { "no" });
            let diff = versus_paper(&r.system, r.paper_system);
            let _ = writeln!(
                md,
                "| {} | {} | {} | {overlap} | {} | {} | {diff} |",
                r.level,
                show(&r.baseline, 1),
                show(&r.system, 1),
                r.paper_baseline,
                r.paper_system
            );
        }
        md += "\n## Memory ablation (takeover rate over all trips)\n\n| arm | ours % | paper % | ours − paper |\n|---|--:|--:|--:|\n";
        for r in &self.ablation {
            let diff = versus_paper(&r.ours, r.paper);
            let _ = writeln!(
                md,
                "| {} | {} | {} | {diff} |",
                r.arm,
                show(&r.ours, 1),
                r.paper
            );
        }
        md += "\n## Ratings (1–5), system against baseline, one-sided Wilcoxon signed-rank\n\n| aspect | baseline median | system median | p | seeds with p < 0.05 |\n|---|--:|--:|--:|--:|\n";
        for r in &self.ratings {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} of {} |",
                r.aspect,
                show(&r.baseline_median, 1),
                show(&r.system_median, 1),
                show(&r.p_value, 4),
                r.significant_seeds,
                r.seeds
            );
        }
        md += "\n## Simulator fidelity: our vehicle model against CommonRoad's single-track model\n\n";
        match &self.fidelity_skipped {
            Some(why) => {
                let _ = writeln!(md, "Not run: {why}.");
            }
            None => {
                md += "Equal axle stiffness: both models claim validity there (one normalised cornering stiffness, as CommonRoad's ST model has); without it our rear axle is stiffer by design (the car understeers).\n\n| manoeuvre | equal axle stiffness | peak a_y difference % | peak yaw-rate difference % | RMS a_y difference, % of peak | end position difference, m |\n|---|---|--:|--:|--:|--:|\n";
                for r in &self.fidelity {
                    let _ = writeln!(
                        md,
                        "| {} | {} | {:+.2} | {:+.2} | {:.2} | {:.2} |",
                        r.manoeuvre,
                        if r.equal_axle_stiffness { "yes" } else { "no" },
                        r.peak_ay_difference_pct,
                        r.peak_yaw_rate_difference_pct,
                        r.rms_ay_difference_pct_of_peak,
                        r.end_position_difference_m
                    );
                }
            }
        }
        if !self.figures.is_empty() {
            md += "\n## Figures\n\n";
            for f in &self.figures {
                let _ = writeln!(md, "![{f}]({f})\n");
            }
        }
        md
    }

    /// `{file name: svg}` for the bar charts: takeover by level, the
    /// ablation, the latency per backend.
    pub fn bar_figures(&self) -> Vec<(String, String)> {
        let mean = |s: &Option<Spread>| s.map_or(0.0, |s| s.mean);
        let takeover: Vec<BarGroup> = self
            .takeover
            .iter()
            .map(|r| BarGroup {
                label: format!("level {}", r.level),
                values: vec![
                    mean(&r.baseline),
                    mean(&r.system),
                    r.paper_baseline,
                    r.paper_system,
                ],
            })
            .collect();
        let ablation: Vec<BarGroup> = self
            .ablation
            .iter()
            .map(|r| BarGroup {
                label: r.arm.replace('_', " "),
                values: vec![mean(&r.ours), r.paper],
            })
            .collect();
        let latency: Vec<BarGroup> = self
            .latency
            .iter()
            .filter(|r| r.skipped.is_none())
            .map(|r| BarGroup {
                label: r.backend.clone(),
                values: vec![r.p50_ms.unwrap_or(0.0), r.p95_ms.unwrap_or(0.0)],
            })
            .collect();
        let mut out = vec![
            (
                "takeover_by_level.svg".to_string(),
                bar_chart_svg(
                    "Takeover rate by directness level (mean over seeds)",
                    "takeover rate, %",
                    &["baseline", "system", "paper baseline", "paper system"],
                    &takeover,
                    Some(100.0),
                ),
            ),
            (
                "memory_ablation.svg".to_string(),
                bar_chart_svg(
                    "Memory ablation (mean over seeds)",
                    "takeover rate, %",
                    &["ours", "paper"],
                    &ablation,
                    Some(100.0),
                ),
            ),
        ];
        if !latency.is_empty() {
            out.push((
                "latency.svg".to_string(),
                bar_chart_svg(
                    "Decision latency per backend",
                    "ms",
                    &["p50", "p95"],
                    &latency,
                    None,
                ),
            ));
        }
        out
    }
}

/// One scenario's traces: for each weather, the baseline's trip and the
/// policy's, as speed, acceleration, lateral error and steering panels
/// (one row per signal, one column per weather).
pub fn trace_figure(
    scenario: ScenarioKind,
    request: &str,
    trips: &[(TripLog, TripLog)],
    policy: &str,
) -> String {
    type Signal = (&'static str, &'static str, fn(&crate::sim::Sample) -> f64);
    let signals: [Signal; 4] = [
        ("speed", "m/s", |s| s.vx),
        ("acceleration", "m/s²", |s| s.ax),
        ("lateral error", "m", |s| s.e_y),
        ("steering", "rad", |s| s.steer),
    ];
    let mut panels = vec![];
    for (name, unit, f) in signals {
        for (base, pol) in trips {
            let line = |label: &str, log: &TripLog| Line {
                name: label.to_string(),
                points: log.samples.iter().map(|s| (s.t, f(s))).collect(),
            };
            panels.push(Panel {
                title: format!("{name}, {}", base.weather.name()),
                y_label: unit.to_string(),
                lines: vec![
                    line("baseline", base),
                    line(&format!("{policy}: \"{request}\""), pol),
                ],
            });
        }
    }
    panel_grid_svg(
        &format!("{}: baseline against {policy}", scenario.name()),
        "time, s",
        trips.len().max(1),
        &panels,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_settings_parse_and_hold_five_seeds() {
        let s = PaperSettings::shipped().unwrap();
        assert!(s.full.seeds >= 5, "the issue's floor: five seeds");
        assert!(s.quick.seeds >= 2);
        for k in ScenarioKind::ALL {
            assert!(
                s.trace.contains_key(k.name()),
                "no traced request for {k:?}"
            );
        }
        assert_eq!(s.paper.takeover_system_by_level, [5.56, 6.06, 8.33]);
    }

    #[test]
    fn a_spread_summarises_seeds() {
        let s = Spread::of(&[1.0, 2.0, 3.0, f64::NAN]).unwrap();
        assert_eq!((s.n, s.mean, s.min, s.max), (3, 2.0, 1.0, 3.0));
        assert!((s.sd - 1.0).abs() < 1e-12);
        assert!(s.covers(2.5) && !s.covers(3.5));
        let t = Spread::of(&[3.2, 4.0]).unwrap();
        assert!(!s.overlaps(&t));
        assert!(s.overlaps(&Spread::of(&[2.9]).unwrap()));
        assert!(Spread::of(&[]).is_none());
        assert_eq!(s.show(1), "2.0 ± 1.0 [1.0, 3.0]");
    }

    #[test]
    fn latency_stages_are_medians_per_stage() {
        let stages = vec![
            serde_json::json!({"prefill_ms": 10.0, "decode_ms": 100.0}),
            serde_json::json!({"prefill_ms": 30.0, "decode_ms": 300.0}),
            serde_json::json!({"prefill_ms": 20.0, "decode_ms": 200.0, "note": "x"}),
        ];
        let r = LatencyRow::measured("llm", &[120.0, 330.0, 220.0], &stages, 1);
        assert_eq!(r.p50_ms, Some(220.0));
        assert_eq!(r.max_ms, Some(330.0));
        assert_eq!(r.stages_ms["prefill_ms"], 20.0);
        assert_eq!(r.stages_ms["decode_ms"], 200.0);
        assert!(!r.stages_ms.contains_key("note"));
    }

    #[test]
    fn a_fidelity_row_reads_the_comparison_script() {
        let v = serde_json::json!({
            "manoeuvre": "step_steer", "equal_axle_stiffness": true,
            "peak_ay": {"difference_pct": 0.4}, "peak_yaw_rate": {"difference_pct": -0.2},
            "rms_ay_difference_pct_of_peak": 1.1,
            "end": {"ours": {"x": 3.0, "y": 4.0}, "commonroad": {"x": 0.0, "y": 0.0}}
        });
        let r = FidelityRow::from_comparison(&v).unwrap();
        assert_eq!(r.end_position_difference_m, 5.0);
        assert_eq!(r.peak_ay_difference_pct, 0.4);
        assert!(FidelityRow::from_comparison(&serde_json::json!({"manoeuvre": "x"})).is_none());
    }
}
