//! The co-pilot's runtime: input, model, memory and the control loop run
//! apart and talk by channels; the screen draws a snapshot at a fixed rate,
//! so nothing slow freezes it.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc as std_mpsc;
use std::time::Duration;

use crossterm::event::{Event, MouseButton, MouseEventKind};
use drivetune_speech::{Microphone, SpeechConfig, SpeechError, WhisperProcess};
use thiserror::Error;
use tokio::sync::{mpsc, watch};

use super::keys::{Action, handle_key};
use super::state::{AppState, MatrixShown, ParamShown, RatingDialog, TripPhase, View};
use super::view::draw;
use crate::can::Dbc;
use crate::can::transport::{CanTransport, LinkSpec, in_process_pair, open};
use crate::eval::DriveContext;
use crate::memory::{Embedder, MemoryEntry, MemoryStore, Outcome, Presets, Profile, Retrieved};
use crate::policy::{
    ActionMatrix, Param, PolicyDecision, PolicyInput, PolicyModel, Ranges, Style, decide,
    system_message,
};
use crate::scene::SceneDescription;
use crate::sim::{Scenario, Weather};
use crate::vehicle::{
    LiveReport, LoopCommand, LoopEnd, NodeRunOptions, Pacing, SafetyLimits, SimVehicleNode,
    Telemetry, run_lockstep,
};

#[derive(Debug, Error)]
pub enum TuiError {
    #[error(transparent)]
    Memory(#[from] crate::memory::MemoryError),
    #[error("asset: {0}")]
    Asset(String),
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
    #[error("vehicle link: {0}")]
    Link(#[from] crate::can::transport::TransportError),
    #[error("{0}")]
    Other(String),
}

pub struct AppConfig {
    pub user: String,
    pub scenario: String,
    pub weather: Weather,
    pub data_dir: PathBuf,
    pub memory_uri: String,
    pub embedder: Arc<dyn Embedder>,
    /// None: the simulated vehicle in-process.
    pub link: Option<LinkSpec>,
    pub color: bool,
    pub frame_rate_hz: f64,
    /// Retrieved history entries per decision.
    pub k: usize,
    /// `builtin`, or `llm` / `llm-full` (the language model of assets/llm/model.toml).
    pub model: String,
    /// Push-to-talk: open the microphone and start the speech process.
    pub speech: bool,
}

/// The six numbers with their band and change, for the screen.
pub fn matrix_shown(
    ranges: &Ranges,
    scenario: Option<&str>,
    m: ActionMatrix,
    previous: Option<ActionMatrix>,
    style: Option<Style>,
) -> MatrixShown {
    let params = Param::ALL
        .iter()
        .map(|&p| {
            let v = m.get(p);
            let band = Style::ALL
                .into_iter()
                .find(|s| ranges.param(p).style(*s, scenario).contains(v));
            ParamShown {
                param: p,
                value: v,
                band,
                delta: previous.map_or(0.0, |q| v - q.get(p)),
            }
        })
        .collect();
    MatrixShown {
        matrix: m,
        style,
        params,
    }
}

enum Event2 {
    Term(Event),
    /// What a key would do, from elsewhere: a transcript submits like Enter.
    Act(Action),
    SpeechReady(Box<SpeechParts>),
    SpeechStatus(String),
    Decided(Result<(PolicyDecision, Vec<Retrieved>, String), String>),
    TripOver(Box<(LiveReport, Option<String>)>),
    ModelLoaded(Result<Arc<dyn PolicyModel>, String>),
    Memory(Result<Vec<MemoryEntry>, String>),
}

type SpeechParts = (
    Result<Microphone, SpeechError>,
    Result<WhisperProcess, SpeechError>,
);

/// Push-to-talk: the microphone and the speech process, once both are up.
#[derive(Default)]
struct Speech {
    mic: Option<Microphone>,
    whisper: Option<Arc<std::sync::Mutex<WhisperProcess>>>,
    config: Option<SpeechConfig>,
    transcribing: bool,
}

impl Speech {
    /// Ctrl-T: start listening, or stop and transcribe off the screen's thread.
    fn push_to_talk(&mut self, s: &mut AppState, tx: &mpsc::UnboundedSender<Event2>) {
        let (Some(mic), Some(whisper)) = (&self.mic, &self.whisper) else {
            s.status = format!("{}: type your request", s.speech);
            return;
        };
        if !mic.is_recording() {
            if self.transcribing {
                s.status = "still transcribing the last request".into();
                return;
            }
            mic.start();
            s.speech = "listening: speak, then Ctrl-T".into();
            s.status = "listening".into();
            return;
        }
        let audio = match mic.stop() {
            Ok((audio, capped)) => {
                if capped {
                    s.error("that request hit the 30 s cap; the rest was not heard");
                }
                audio
            }
            Err(e) => {
                s.speech = format!("microphone: {e}");
                return;
            }
        };
        self.transcribing = true;
        s.speech = "transcribing ...".into();
        let (whisper, tx) = (whisper.clone(), tx.clone());
        tokio::task::spawn_blocking(move || {
            let r = whisper
                .lock()
                .map_err(|_| SpeechError::Process {
                    why: "an earlier transcription failed".into(),
                })
                .and_then(|mut w| w.transcribe(&audio));
            let _ = match r {
                Ok(t) if !t.text.is_empty() => {
                    let _ = tx.send(Event2::SpeechStatus(format!(
                        "heard in {:.1} s (confidence {:.2}); Ctrl-T to talk",
                        t.elapsed_ms / 1000.0,
                        t.confidence
                    )));
                    tx.send(Event2::Act(Action::Submit(t.text)))
                }
                Ok(_) => tx.send(Event2::SpeechStatus(
                    "no words heard; Ctrl-T to try again".into(),
                )),
                Err(e) => tx.send(Event2::SpeechStatus(format!("{e}; Ctrl-T to try again"))),
            };
        });
    }

    /// The meter's value (0-1 over -60..0 dBFS), and the length cap.
    fn tick(&mut self, s: &mut AppState, tx: &mpsc::UnboundedSender<Event2>) {
        let Some(mic) = &self.mic else { return };
        s.level = ((mic.level_dbfs() + 60.0) / 60.0).clamp(0.0, 1.0);
        let cap = self.config.as_ref().map_or(30.0, |c| c.max_utterance_s);
        if mic.is_recording() && mic.recorded_s() >= cap {
            self.push_to_talk(s, tx);
        }
    }
}

struct Trip {
    matrix_tx: watch::Sender<ActionMatrix>,
    telemetry: watch::Receiver<Telemetry>,
    commands: std_mpsc::Sender<LoopCommand>,
    /// The memory entry of this trip's latest decision.
    entry_id: Option<String>,
    last_instruction: Option<String>,
}

fn end_reason(r: &LiveReport) -> String {
    match r.end {
        LoopEnd::RouteDone => "route done".into(),
        LoopEnd::Takeover => format!(
            "takeover ({})",
            r.takeovers.last().map_or("driver", |t| t.reason.as_str())
        ),
        LoopEnd::WatchdogStop => "controlled stop: vehicle feedback lost".into(),
        LoopEnd::EmergencyStop => "emergency stop".into(),
        LoopEnd::NeverReady => "the vehicle never reported ready".into(),
        LoopEnd::MaxTicks => "time limit".into(),
    }
}

fn start_trip(
    cfg: &AppConfig,
    ctx: &DriveContext,
    scenario: &Scenario,
    matrix: ActionMatrix,
    events: mpsc::UnboundedSender<Event2>,
) -> Result<Trip, TuiError> {
    let dbc = Dbc::shipped().map_err(|e| TuiError::Asset(e.to_string()))?;
    let (matrix_tx, matrix_rx) = watch::channel(matrix);
    let (tel_tx, telemetry) = watch::channel(Telemetry::default());
    let (cmd_tx, cmd_rx) = std_mpsc::channel();
    let mut node_thread = None;
    let link: Box<dyn CanTransport> = match &cfg.link {
        Some(spec) => open(spec)?,
        None => {
            let (car, mut vehicle) = in_process_pair();
            let node = SimVehicleNode::new(
                dbc.clone(),
                scenario.clone(),
                ctx.weather.get(cfg.weather),
                ctx.vehicle.clone(),
                1,
            );
            node_thread = Some(std::thread::spawn(move || {
                run_lockstep(
                    node,
                    &mut vehicle,
                    NodeRunOptions {
                        real_time: true,
                        ..NodeRunOptions::default()
                    },
                )
            }));
            Box::new(car)
        }
    };
    let pacing = if node_thread.is_some() {
        Pacing::Lockstep {
            timeout: Duration::from_millis(500),
        }
    } else {
        Pacing::RealTime
    };
    let limits = SafetyLimits::shipped().map_err(|e| TuiError::Asset(e.to_string()))?;
    let mut live = ctx
        .live_loop(link, dbc, limits, scenario, matrix_rx)
        .with_pacing(pacing)
        .with_telemetry(tel_tx)
        .with_commands(cmd_rx);
    let max_ticks = ctx.max_ticks(scenario);
    let weather = cfg.weather;
    let final_matrix = matrix_tx.subscribe();
    std::thread::spawn(move || {
        let report = live.run(max_ticks);
        drop(live);
        let metrics = node_thread.and_then(|h| h.join().ok()).map(|node| {
            let m =
                crate::eval::trip_metrics(&node.trip_log(*final_matrix.borrow(), weather), None);
            serde_json::json!({
                "trip_time_s": m.trip_time, "max_lateral_error_m": m.max_lateral_error,
                "mean_abs_ax": m.mean_abs_ax, "mean_abs_ay": m.mean_abs_ay, "min_ttc_s": m.min_ttc,
            })
            .to_string()
        });
        let _ = events.send(Event2::TripOver(Box::new((report, metrics))));
    });
    Ok(Trip {
        matrix_tx,
        telemetry,
        commands: cmd_tx,
        entry_id: None,
        last_instruction: None,
    })
}

/// Runs the co-pilot until the passenger quits. Errors that happen before the
/// screen is up (a missing profile) are returned; later ones are shown.
pub async fn run(cfg: AppConfig) -> Result<(), TuiError> {
    let ctx = DriveContext::shipped().map_err(|e| TuiError::Other(e.to_string()))?;
    let presets = Presets::shipped().map_err(|e| TuiError::Asset(e.to_string()))?;
    let profile = Profile::load(&cfg.user, &cfg.data_dir.join("profiles"), &presets)?;
    let scenario = Scenario::by_name(&cfg.scenario).map_err(|e| TuiError::Other(e.to_string()))?;
    let ranges = ctx.envelope.ranges().clone();
    let start = profile.start_matrix(&ranges, Some(&scenario.name));
    let mut s = AppState::new(
        &profile.name,
        &profile.display_name,
        &scenario.name,
        matrix_shown(
            &ranges,
            Some(&scenario.name),
            start,
            None,
            Some(profile.preset.style),
        ),
    );
    s.color = cfg.color;
    s.weather = cfg.weather.to_string();
    s.link = cfg
        .link
        .as_ref()
        .map_or("sim (in-process CAN)".to_string(), |l| format!("{l:?}"));
    s.scene = SceneDescription::from_weather(cfg.weather).text;
    // A memory that cannot be opened (locked, damaged) is shown, not fatal:
    // the ride goes on and nothing already stored is touched.
    let store = match MemoryStore::open(&cfg.memory_uri, cfg.embedder.clone()).await {
        Ok(st) => Some(Arc::new(st)),
        Err(e) => {
            s.error(format!("memory unavailable: {e}"));
            None
        }
    };
    let builtin = crate::onboard::builtin_model().map_err(|e| TuiError::Asset(e.to_string()))?;
    // Says on screen whether the learned reader is on, and why not.
    s.model = if builtin.understanding().is_some() {
        "builtin + learned reader".into()
    } else {
        "builtin (lexicon alone)".into()
    };
    s.status = builtin.reader_status();
    let mut model: Arc<dyn PolicyModel> = Arc::new(builtin);

    let (tx, mut rx) = mpsc::unbounded_channel::<Event2>();
    // Terminal input on its own thread (crossterm's read blocks).
    {
        let tx = tx.clone();
        std::thread::spawn(move || {
            while let Ok(ev) = crossterm::event::read() {
                if tx.send(Event2::Term(ev)).is_err() {
                    break;
                }
            }
        });
    }
    let refresh_memory = |store: &Option<Arc<MemoryStore>>, user: String| {
        if let Some(st) = store.clone() {
            let tx = tx.clone();
            tokio::spawn(async move {
                let r = st.entries(&user).await.map_err(|e| e.to_string());
                let _ = tx.send(Event2::Memory(r));
            });
        }
    };
    refresh_memory(&store, profile.name.clone());
    // A language model loads once, in the background; the built-in model
    // decides until it is ready (and if it cannot load).
    if let Some(mode) = match cfg.model.as_str() {
        "llm" => Some(crate::llm::OutputMode::Style),
        "llm-full" => Some(crate::llm::OutputMode::Full),
        _ => None,
    } {
        s.status = format!(
            "loading the language model ({}); the built-in model decides meanwhile",
            cfg.model
        );
        let (tx, ranges) = (tx.clone(), ranges.clone());
        tokio::task::spawn_blocking(move || {
            let r = crate::llm::LlmConfig::shipped()
                .map_err(|e| e.to_string())
                .and_then(|mut c| {
                    c.mode = mode;
                    let path = c.model_path();
                    crate::llm::LlmPolicy::open(&path, c, ranges).map_err(|e| e.to_string())
                })
                .map(|p| Arc::new(p) as Arc<dyn PolicyModel>);
            let _ = tx.send(Event2::ModelLoaded(r));
        });
    }

    // Push-to-talk: the microphone and the speech process start in the
    // background; typing works meanwhile and whatever is missing is shown.
    let mut speech = Speech::default();
    if cfg.speech {
        s.speech = "speech starting ...".into();
        let (tx, data_dir) = (tx.clone(), cfg.data_dir.clone());
        match SpeechConfig::shipped() {
            Ok(config) => {
                speech.config = Some(config.clone());
                tokio::task::spawn_blocking(move || {
                    let mic = Microphone::open(None, &config);
                    let _ = std::fs::create_dir_all(data_dir.join("logs"));
                    let log = data_dir.join("logs").join("whisper.log");
                    let whisper = WhisperProcess::spawn(&config, None, Some(&log));
                    let _ = tx.send(Event2::SpeechReady(Box::new((mic, whisper))));
                });
            }
            Err(e) => s.speech = e.to_string(),
        }
    } else {
        s.speech = "speech off (--no-speech): type your request".into();
    }

    let mut terminal = ratatui::init();
    let _ = crossterm::execute!(std::io::stdout(), crossterm::event::EnableMouseCapture);
    let mut trip = match start_trip(&cfg, &ctx, &scenario, start, tx.clone()) {
        Ok(t) => Some(t),
        Err(e) => {
            s.error(format!("cannot start the trip: {e}"));
            None
        }
    };
    if !s.status.starts_with("loading") {
        s.status = "engaging".into();
    }
    let mut trip_takeover = false;
    let mut frames_this_second = 0u32;
    let mut second_began = std::time::Instant::now();
    let mut trip_metrics: Option<String> = None;
    let mut frame =
        tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.frame_rate_hz.max(1.0)));
    frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let result = loop {
        tokio::select! {
            _ = frame.tick() => {
                if let Some(t) = &trip {
                    let tel = t.telemetry.borrow().clone();
                    if tel.engaged && s.trip == TripPhase::Starting {
                        s.trip = TripPhase::Driving;
                        s.status = "engaged: driving".into();
                    }
                    s.absorb(tel);
                }
                speech.tick(&mut s, &tx);
                if let Err(e) = terminal.draw(|f| draw(f, &s)) {
                    break Err(TuiError::Terminal(e));
                }
                frames_this_second += 1;
                if second_began.elapsed() >= Duration::from_secs(1) {
                    s.fps = frames_this_second as f64 / second_began.elapsed().as_secs_f64();
                    frames_this_second = 0;
                    second_began = std::time::Instant::now();
                }
            }
            Some(ev) = rx.recv() => match ev {
                ev @ (Event2::Term(Event::Key(_)) | Event2::Act(_)) => {
                    let action = match ev {
                        Event2::Term(Event::Key(k)) => handle_key(&mut s, k),
                        Event2::Act(a) => Some(a),
                        _ => None,
                    };
                    let Some(action) = action else { continue };
                    match action {
                        Action::Quit => break Ok(()),
                        Action::EmergencyStop => {
                            if let Some(t) = &trip {
                                let _ = t.commands.send(LoopCommand::EmergencyStop);
                                s.status = "EMERGENCY STOP".into();
                            }
                        }
                        Action::ToggleEngage => {
                            if let Some(t) = &trip && s.telemetry.engaged {
                                let _ = t.commands.send(LoopCommand::Disengage);
                                s.status = "disengaging: the driver has the car".into();
                            } else {
                                s.status = "rate the trip first, then Ctrl-E or n engages a new one".into();
                            }
                        }
                        Action::PushToTalk => speech.push_to_talk(&mut s, &tx),
                        Action::Submit(text) => {
                            s.heard = Some(text.clone());
                            s.thinking = true;
                            s.reasoning.clear();
                            s.status = "thinking".into();
                            if let Some(t) = trip.as_mut() {
                                t.last_instruction = Some(text.clone());
                            }
                            let (store, model, ranges, env) =
                                (store.clone(), model.clone(), ranges.clone(), ctx.envelope.clone());
                            let (user, display, sc, weather, current, k) = (
                                profile.name.clone(), profile.display_name.clone(), scenario.name.clone(),
                                cfg.weather, s.matrix.matrix, cfg.k,
                            );
                            let tx = tx.clone();
                            tokio::spawn(async move {
                                let retrieved = match &store {
                                    Some(st) => st.retrieve(&user, &text, Some(&sc), k).await.unwrap_or_else(|e| {
                                        tracing::warn!("retrieval failed: {e}");
                                        vec![]
                                    }),
                                    None => vec![],
                                };
                                let history: Vec<_> = retrieved.iter().map(|r| r.entry.to_history()).collect();
                                let r = tokio::task::spawn_blocking(move || {
                                    let scene = SceneDescription::from_weather(weather);
                                    let sys = system_message(&ranges, &display, Some(&sc), &scene.text);
                                    decide(model.as_ref(), &env, &current, &PolicyInput {
                                        instruction: &text,
                                        system_message: &sys,
                                        frame: None,
                                        scene_hint: Some(scene),
                                        history: &history,
                                        scenario: Some(&sc),
                                    })
                                    .map(|d| (d, retrieved, text))
                                    .map_err(|e| e.to_string())
                                })
                                .await
                                .unwrap_or_else(|e| Err(format!("the model task failed: {e}")));
                                let _ = tx.send(Event2::Decided(r));
                            });
                        }
                        Action::SaveRating { rating, words } => {
                            s.rating = None;
                            s.trip = TripPhase::Done;
                            let outcome = Outcome {
                                rating,
                                feedback: words,
                                takeover: trip_takeover,
                                metrics: trip_metrics.clone(),
                            };
                            save_rating(&store, &profile.name, &scenario.name, &mut s, trip.as_ref(), outcome).await;
                            refresh_memory(&store, profile.name.clone());
                        }
                        Action::NextTrip => {
                            s.takeovers.clear();
                            s.charts = Default::default();
                            s.trip_number += 1;
                            s.trip = TripPhase::Starting;
                            s.status = "engaging".into();
                            match start_trip(&cfg, &ctx, &scenario, s.matrix.matrix, tx.clone()) {
                                Ok(t) => trip = Some(t),
                                Err(e) => s.error(format!("cannot start the trip: {e}")),
                            }
                        }
                    }
                }
                Event2::Term(Event::Mouse(m)) => {
                    // A click on the title row picks the view under it.
                    if m.kind == MouseEventKind::Down(MouseButton::Left) && m.row == 0 {
                        s.view = match m.column {
                            0..=10 => View::Passenger,
                            11..=19 => View::Monitor,
                            20..=27 => View::Memory,
                            _ => s.view,
                        };
                    }
                }
                Event2::Term(_) => {} // resize: the next frame draws at the new size
                Event2::Decided(Ok((d, retrieved, text))) => {
                    s.thinking = false;
                    let previous = s.matrix.matrix;
                    s.matrix = matrix_shown(&ranges, Some(&scenario.name), d.matrix, Some(previous), Some(d.style));
                    s.reasoning = d.reasoning.clone();
                    s.scene = d.scene_description.text.clone();
                    s.clamps = d.clamps.clone();
                    s.retrieved = retrieved;
                    s.status = format!("new matrix in force ({}), {:.1} ms", d.style, d.latency.as_secs_f64() * 1e3);
                    if let Some(t) = trip.as_mut() {
                        if s.trip != TripPhase::Done {
                            t.matrix_tx.send_replace(d.matrix);
                        }
                        if let Some(st) = &store {
                            let mut e = MemoryEntry::new(&text, &d.scene_description.text, d.matrix, &d.reasoning);
                            e.scenario = Some(scenario.name.clone());
                            e.weather = Some(cfg.weather.to_string());
                            e.style = Some(d.style.to_string());
                            match st.add(&profile.name, std::slice::from_ref(&e)).await {
                                Ok(()) => t.entry_id = Some(e.id),
                                Err(err) => s.error(format!("memory write failed: {err}")),
                            }
                        }
                    }
                    refresh_memory(&store, profile.name.clone());
                }
                Event2::SpeechReady(parts) => {
                    let (mic, whisper) = *parts;
                    s.speech = match (&mic, &whisper) {
                        (Ok(m), Ok(_)) => format!("Ctrl-T to talk ({})", m.device_name()),
                        (Err(e), _) | (_, Err(e)) => e.to_string(),
                    };
                    speech.mic = mic.ok();
                    speech.whisper = whisper.ok().map(|w| Arc::new(std::sync::Mutex::new(w)));
                }
                Event2::SpeechStatus(text) => {
                    speech.transcribing = false;
                    s.speech = text;
                }
                Event2::Decided(Err(e)) => {
                    s.thinking = false;
                    s.error(format!("no new matrix (the one in force stays): {e}"));
                }
                Event2::TripOver(b) => {
                    let (report, metrics) = *b;
                    s.takeovers.extend(report.takeovers.iter().cloned());
                    let why = end_reason(&report);
                    trip_takeover = report.end == LoopEnd::Takeover;
                    trip_metrics = metrics.clone();
                    s.status = format!("trip over: {why}; rate it");
                    s.trip = TripPhase::Ended { why };
                    s.telemetry.engaged = false;
                    s.rating = Some(RatingDialog::default());
                    if let (Some(t), Some(st), Some(m)) = (&trip, &store, metrics)
                        && let Some(id) = &t.entry_id
                    {
                        let outcome = Outcome {
                            metrics: Some(m),
                            takeover: trip_takeover,
                            ..Outcome::default()
                        };
                        if let Err(e) = st.record_outcome(&profile.name, id, &outcome).await {
                            s.error(format!("trip metrics not stored: {e}"));
                        }
                    }
                }
                Event2::ModelLoaded(Ok(m)) => {
                    s.model = m.name().to_string();
                    s.status = format!("language model ready: {}", s.model);
                    model = m;
                }
                Event2::ModelLoaded(Err(e)) => {
                    s.error(format!("the language model did not load, the built-in model decides: {e}"));
                }
                Event2::Memory(Ok(entries)) => {
                    let n = entries.len();
                    s.memory_recent = entries.into_iter().skip(n.saturating_sub(50)).collect();
                }
                Event2::Memory(Err(e)) => s.error(format!("memory: {e}")),
            }
        }
    };
    // Leaving mid-trip hands the car back to the driver.
    if let Some(t) = &trip {
        let _ = t.commands.send(LoopCommand::Disengage);
    }
    let _ = crossterm::execute!(std::io::stdout(), crossterm::event::DisableMouseCapture);
    ratatui::restore();
    result
}

async fn save_rating(
    store: &Option<Arc<MemoryStore>>,
    user: &str,
    scenario: &str,
    s: &mut AppState,
    trip: Option<&Trip>,
    outcome: Outcome,
) {
    let Some(st) = store else {
        s.error("memory unavailable: the rating was not stored");
        return;
    };
    let id = match trip.and_then(|t| t.entry_id.clone()) {
        Some(id) => id,
        None => {
            // A trip without a request is still a trip the passenger rated.
            let mut e = MemoryEntry::new(
                trip.and_then(|t| t.last_instruction.as_deref())
                    .unwrap_or("(no request)"),
                &s.scene,
                s.matrix.matrix,
                "the matrix in force, no request during the trip",
            );
            e.scenario = Some(scenario.to_string());
            e.weather = Some(s.weather.clone());
            e.style = s.matrix.style.map(|x| x.to_string());
            if let Err(err) = st.add(user, std::slice::from_ref(&e)).await {
                s.error(format!("memory write failed: {err}"));
                return;
            }
            e.id
        }
    };
    match st.record_outcome(user, &id, &outcome).await {
        Ok(()) => {
            s.status = match outcome.rating {
                Some(r) => format!("rating {r} saved to your memory; n = next trip"),
                None => "skipped: remembered without a rating; n = next trip".into(),
            }
        }
        Err(e) => s.error(format!("rating not stored: {e}")),
    }
}
