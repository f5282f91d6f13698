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

use super::keys::{Action, handle_key, heard};
use super::state::{AppState, MatrixShown, ParamShown, RatingDialog, TripPhase, View};
use super::view::draw;
use crate::can::transport::LinkSpec;
use crate::control::RoadEstimate;
use crate::copilot::{
    AppContext, Camera, Decision, Passenger, Session, SimulatedCar, Situation, TripResult,
    TripRunner, Vehicle,
};
use crate::domain::ScenarioKind;
use crate::memory::{Embedder, MemoryEntry, MemoryStore, Outcome, Presets, Profile};
use crate::onboard::{Backend, LlmOverrides, open_language_model};
use crate::policy::{ActionMatrix, Param, PolicyModel, Ranges, Style};
use crate::sim::{Scenario, Weather};
use crate::vehicle::{LiveReport, LoopCommand, LoopEnd, Telemetry};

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
    pub scenario: ScenarioKind,
    pub weather: Weather,
    pub data_dir: PathBuf,
    /// The memory (a directory or the fleet's object store).
    pub memory: crate::memory::MemoryLocation,
    pub embedder: Arc<dyn Embedder>,
    /// None: the simulated vehicle in-process.
    pub link: Option<LinkSpec>,
    pub color: bool,
    pub frame_rate_hz: f64,
    /// Retrieved history entries per decision.
    pub k: usize,
    /// `builtin`, or `llm` / `llm-style` / `llm-full` (the language model of assets/llm/model.toml).
    pub model: Backend,
    /// Push-to-talk: open the microphone and start the speech process.
    pub speech: bool,
    /// Run the control loop's thread in the real-time mode (SCHED_FIFO,
    /// locked memory) as far as the system allows; the monitor says what
    /// it got.
    pub realtime: bool,
}

/// The six numbers with their band and change, for the screen.
pub fn matrix_shown(
    ranges: &Ranges,
    scenario: Option<ScenarioKind>,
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
    Decided(Result<(Box<Decision>, String), String>),
    /// What the model has written so far of the decision under way.
    Partial(String),
    TripOver(Box<(LiveReport, Option<String>)>),
    ModelLoaded(Result<Arc<dyn PolicyModel>, String>),
    Memory(Result<Vec<MemoryEntry>, String>),
    /// A memory write finished: what to say on the status line, or the error.
    Written(Result<String, String>),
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
                    tx.send(Event2::Act(Action::Heard(t.text)))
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

/// What the memory writer is asked to do. Writes run in order on one task,
/// off the screen's loop: a slow LanceDB write never stalls a frame, and a
/// rating always lands after the decision it rates.
enum MemoryJob {
    /// A decision made during trip `trip`.
    Remember { trip: u32, entry: Box<MemoryEntry> },
    /// Trip `trip` ended; its metrics and takeover go to its latest decision.
    TripEnded { trip: u32, outcome: Outcome },
    /// The passenger rated trip `trip`; `unasked` is remembered first when
    /// nothing was requested during it.
    Rated {
        trip: u32,
        unasked: Box<MemoryEntry>,
        outcome: Outcome,
    },
}

/// The single writer of this passenger's memory.
fn spawn_memory_writer(
    session: Session,
    events: mpsc::UnboundedSender<Event2>,
) -> mpsc::UnboundedSender<MemoryJob> {
    let (tx, mut rx) = mpsc::unbounded_channel::<MemoryJob>();
    tokio::spawn(async move {
        let mut latest = std::collections::HashMap::new();
        while let Some(job) = rx.recv().await {
            let sent = match write(&session, &mut latest, job).await {
                Ok(status) => {
                    if let Some(status) = status {
                        let _ = events.send(Event2::Written(Ok(status)));
                    }
                    send_memory_view(&session, &events).await
                }
                Err(e) => events.send(Event2::Written(Err(format!("memory write failed: {e}")))),
            };
            if sent.is_err() {
                break; // the screen is gone
            }
        }
    });
    tx
}

/// One job; `latest` maps a trip to its latest decision's entry. Returns
/// what the status line should say, if anything.
async fn write(
    session: &Session,
    latest: &mut std::collections::HashMap<u32, String>,
    job: MemoryJob,
) -> Result<Option<String>, crate::copilot::SessionError> {
    let said = write_job(session, latest, job).await?;
    // A fleet store out of reach: the write waits in the car's queue; say so.
    let waiting = session.waiting_writes().unwrap_or(0);
    Ok(if waiting > 0 {
        Some(format!(
            "{}{}",
            said.map(|s| format!("{s}; ")).unwrap_or_default(),
            crate::memory::queued_note(waiting)
        ))
    } else {
        said
    })
}

async fn write_job(
    session: &Session,
    latest: &mut std::collections::HashMap<u32, String>,
    job: MemoryJob,
) -> Result<Option<String>, crate::copilot::SessionError> {
    match job {
        MemoryJob::Remember { trip, entry } => {
            latest.insert(trip, session.remember(*entry).await?);
            Ok(None)
        }
        MemoryJob::TripEnded { trip, outcome } => {
            if let Some(id) = latest.get(&trip) {
                session.finish(id, &outcome).await?;
            }
            Ok(None)
        }
        MemoryJob::Rated {
            trip,
            unasked,
            outcome,
        } => {
            let id = match latest.get(&trip) {
                Some(id) => id.clone(),
                None => session.remember(*unasked).await?,
            };
            session.finish(&id, &outcome).await?;
            Ok(Some(match outcome.rating {
                Some(r) => format!("rating {r} saved to your memory; n = next trip"),
                None => "skipped: remembered without a rating; n = next trip".into(),
            }))
        }
    }
}

/// The memory view's entries, read (again) and sent to the screen.
async fn send_memory_view(
    session: &Session,
    events: &mpsc::UnboundedSender<Event2>,
) -> Result<(), mpsc::error::SendError<Event2>> {
    let Some(store) = session.memory() else {
        return Ok(());
    };
    let r = store
        .entries(&session.passenger().name)
        .await
        .map_err(|e| e.to_string());
    events.send(Event2::Memory(r))
}

struct Trip {
    matrix_tx: watch::Sender<ActionMatrix>,
    telemetry: watch::Receiver<Telemetry>,
    commands: std_mpsc::Sender<LoopCommand>,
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
        LoopEnd::IntegrityStop => format!(
            "controlled stop: {}",
            r.stop_reason.as_deref().unwrap_or("message integrity")
        ),
        LoopEnd::EmergencyStop => "emergency stop".into(),
        LoopEnd::NeverReady => "the vehicle never reported ready".into(),
        LoopEnd::MaxTicks => "time limit".into(),
    }
}

/// Starts a trip on its own thread (the simulated car paced by the wall
/// clock, or the link); the screen hears of its end by `events`.
fn start_trip(
    cfg: &AppConfig,
    ctx: &AppContext,
    scenario: &Scenario,
    road: RoadEstimate,
    matrix: ActionMatrix,
    events: mpsc::UnboundedSender<Event2>,
) -> Result<Trip, TuiError> {
    let (matrix_tx, matrix_rx) = watch::channel(matrix);
    let (tel_tx, telemetry) = watch::channel(Telemetry::default());
    let (cmd_tx, cmd_rx) = std_mpsc::channel();
    let vehicle = match &cfg.link {
        Some(spec) => Vehicle::Link(spec.clone()),
        None => Vehicle::Simulated(SimulatedCar {
            real_time: true,
            ..SimulatedCar::new(cfg.weather, 1)
        }),
    };
    let weather = cfg.weather;
    let final_matrix = matrix_tx.subscribe();
    TripRunner::new(ctx, scenario, vehicle, matrix_rx)
        .map_err(|e| TuiError::Other(e.to_string()))?
        .with_road(Some(road))
        .realtime(cfg.realtime)
        .with_telemetry(tel_tx)
        .with_commands(cmd_rx)
        .spawn(move |r| {
            let (report, metrics) = match r {
                Ok(TripResult { report, node }) => {
                    let metrics = node.map(|node| {
                        let log = node.trip_log(*final_matrix.borrow(), weather);
                        let m = crate::eval::trip_metrics(&log, None);
                        serde_json::json!({
                            "trip_time_s": m.trip_time, "max_lateral_error_m": m.max_lateral_error,
                            "mean_abs_ax": m.mean_abs_ax, "mean_abs_ay": m.mean_abs_ay, "min_ttc_s": m.min_ttc,
                        })
                        .to_string()
                    });
                    (report, metrics)
                }
                Err(e) => {
                    tracing::warn!("trip failed: {e}");
                    return;
                }
            };
            let _ = events.send(Event2::TripOver(Box::new((report, metrics))));
        });
    Ok(Trip {
        matrix_tx,
        telemetry,
        commands: cmd_tx,
        last_instruction: None,
    })
}

/// The running co-pilot: the passenger's session, the trip, the screen's
/// state and the channels the background tasks answer on.
struct App {
    cfg: AppConfig,
    ctx: AppContext,
    session: Session,
    scenario: Scenario,
    at: Situation,
    road: RoadEstimate,
    s: AppState,
    trip: Option<Trip>,
    trip_takeover: bool,
    trip_metrics: Option<String>,
    speech: Speech,
    events: mpsc::UnboundedSender<Event2>,
    memory: Option<mpsc::UnboundedSender<MemoryJob>>,
}

impl App {
    /// Loads what the co-pilot needs; what fails here (a missing profile)
    /// is returned before the screen is up.
    async fn new(cfg: AppConfig, events: mpsc::UnboundedSender<Event2>) -> Result<App, TuiError> {
        let ctx = AppContext::shipped().map_err(|e| TuiError::Other(e.to_string()))?;
        let presets = Presets::shipped().map_err(|e| TuiError::Asset(e.to_string()))?;
        let profile = Profile::load(&cfg.user, &cfg.data_dir.join("profiles"), &presets)?;
        let scenario = Scenario::of(cfg.scenario).map_err(|e| TuiError::Other(e.to_string()))?;
        let ranges = ctx.envelope.ranges().clone();
        let start = profile.start_matrix(&ranges, Some(scenario.kind));
        let shown = matrix_shown(
            &ranges,
            Some(scenario.kind),
            start,
            None,
            Some(profile.preset.style),
        );
        let mut s = AppState::new(&profile.name, &profile.display_name, scenario.kind, shown);
        s.color = cfg.color;
        s.weather = cfg.weather.to_string();
        s.link = cfg
            .link
            .as_ref()
            .map_or("sim (in-process CAN)".to_string(), |l| format!("{l:?}"));
        // A memory that cannot be opened (locked, damaged) is shown, not fatal:
        // the ride goes on and nothing already stored is touched.
        let queue = cfg.data_dir.join(crate::memory::QUEUE_DIR);
        let store =
            match MemoryStore::open_at(&cfg.memory, cfg.embedder.clone(), Some(&queue)).await {
                Ok(st) => Some(Arc::new(st)),
                Err(e) => {
                    s.error(format!("memory unavailable: {e}"));
                    None
                }
            };
        let builtin =
            crate::onboard::builtin_model().map_err(|e| TuiError::Asset(e.to_string()))?;
        // Says on screen whether the learned reader is on, and why not.
        s.model = if builtin.understanding().is_some() {
            "builtin + learned reader".into()
        } else {
            "builtin (lexicon alone)".into()
        };
        s.status = builtin.reader_status();
        let session = Session::new(
            Passenger::new(&profile.name, &profile.display_name),
            Arc::new(builtin),
            ctx.envelope.clone(),
        )
        .with_camera(Camera::simulated())
        .with_memory(store)
        .with_history_size(cfg.k);
        // The scene as the camera shows it, read before the first request;
        // the planner drives with the same reading.
        let at = Situation::new(Some(scenario.kind), Some(cfg.weather));
        let (scene, _) = session.look(&at);
        s.scene = scene.text.clone();
        let road = scene.road();
        let memory = session
            .memory()
            .is_some()
            .then(|| spawn_memory_writer(session.clone(), events.clone()));
        Ok(App {
            cfg,
            ctx,
            session,
            scenario,
            at,
            road,
            s,
            trip: None,
            trip_takeover: false,
            trip_metrics: None,
            speech: Speech::default(),
            events,
            memory,
        })
    }

    fn write_memory(&mut self, job: MemoryJob) {
        match &self.memory {
            Some(tx) => {
                if tx.send(job).is_err() {
                    self.s
                        .error("memory writer stopped: nothing more is stored");
                }
            }
            None => {
                if matches!(job, MemoryJob::Rated { .. }) {
                    self.s
                        .error("memory unavailable: the rating was not stored");
                }
            }
        }
    }

    fn refresh_memory(&self) {
        let (session, events) = (self.session.clone(), self.events.clone());
        tokio::spawn(async move { send_memory_view(&session, &events).await });
    }

    /// A language model loads once, in the background; the built-in model
    /// decides until it is ready (and if it cannot load).
    fn load_language_model(&mut self) {
        let Backend::Llm(mode) = self.cfg.model else {
            return;
        };
        self.s.status = format!(
            "loading the language model ({}); the built-in model decides meanwhile",
            self.cfg.model
        );
        let (tx, ranges) = (self.events.clone(), self.ctx.envelope.ranges().clone());
        tokio::task::spawn_blocking(move || {
            let r = open_language_model(mode, ranges, LlmOverrides::default())
                .map_err(|e| e.to_string())
                .map(|p| Arc::new(p) as Arc<dyn PolicyModel>);
            let _ = tx.send(Event2::ModelLoaded(r));
        });
    }

    /// Push-to-talk: the microphone and the speech process start in the
    /// background; typing works meanwhile and whatever is missing is shown.
    fn start_speech(&mut self) {
        if !self.cfg.speech {
            self.s.speech = "speech off (--no-speech): type your request".into();
            return;
        }
        self.s.speech = "speech starting ...".into();
        let (tx, data_dir) = (self.events.clone(), self.cfg.data_dir.clone());
        match SpeechConfig::shipped() {
            Ok(config) => {
                self.speech.config = Some(config.clone());
                tokio::task::spawn_blocking(move || {
                    let mic = Microphone::open(None, &config);
                    let _ = std::fs::create_dir_all(data_dir.join("logs"));
                    let log = data_dir.join("logs").join("whisper.log");
                    let whisper = WhisperProcess::spawn(&config, None, Some(&log));
                    let _ = tx.send(Event2::SpeechReady(Box::new((mic, whisper))));
                });
            }
            Err(e) => self.s.speech = e.to_string(),
        }
    }

    fn start_trip(&mut self) {
        match start_trip(
            &self.cfg,
            &self.ctx,
            &self.scenario,
            self.road,
            self.s.matrix.matrix,
            self.events.clone(),
        ) {
            Ok(t) => self.trip = Some(t),
            Err(e) => self.s.error(format!("cannot start the trip: {e}")),
        }
    }

    /// One frame: the latest telemetry into the snapshot.
    fn absorb_telemetry(&mut self) {
        if let Some(t) = &self.trip {
            let tel = t.telemetry.borrow().clone();
            if tel.engaged && self.s.trip == TripPhase::Starting {
                self.s.trip = TripPhase::Driving;
                self.s.status = "engaged: driving".into();
            }
            self.s.absorb(tel);
        }
        self.speech.tick(&mut self.s, &self.events);
    }

    /// A request: the session decides on another task; the screen goes on.
    fn submit(&mut self, text: String) {
        self.s.heard = Some(text.clone());
        self.s.thinking = true;
        self.s.reasoning.clear();
        self.s.status = "thinking".into();
        if let Some(t) = self.trip.as_mut() {
            t.last_instruction = Some(text.clone());
        }
        let (session, at, current, tx) = (
            self.session.clone(),
            self.at.clone(),
            self.s.matrix.matrix,
            self.events.clone(),
        );
        let partial_tx = tx.clone();
        tokio::spawn(async move {
            let partial = move |so_far: &str| {
                let _ = partial_tx.send(Event2::Partial(so_far.to_string()));
            };
            let r = session
                .decide_streaming(&text, &at, &current, partial)
                .await
                .map(|d| (Box::new(d), text))
                .map_err(|e| e.to_string());
            let _ = tx.send(Event2::Decided(r));
        });
    }

    fn decided(&mut self, d: Decision, text: &str) {
        let s = &mut self.s;
        s.thinking = false;
        let p = &d.policy;
        let previous = s.matrix.matrix;
        s.matrix = matrix_shown(
            self.ctx.envelope.ranges(),
            Some(self.scenario.kind),
            p.matrix,
            Some(previous),
            Some(p.style),
        );
        s.reasoning = p.reasoning.clone();
        s.scene = p.scene_description.text.clone();
        s.clamps = p.clamps.clone();
        s.retrieved = d.retrieved.clone();
        s.status = format!(
            "new matrix in force ({}), {:.1} ms",
            p.style,
            p.latency.as_secs_f64() * 1e3
        );
        if let Some(note) = &d.memory_note {
            s.error(note.clone());
        }
        if let Some(t) = self.trip.as_mut()
            && s.trip != TripPhase::Done
        {
            t.matrix_tx.send_replace(p.matrix);
        }
        let entry = Box::new(self.session.entry_for(text, &d));
        let trip = self.s.trip_number;
        self.write_memory(MemoryJob::Remember { trip, entry });
    }

    fn trip_over(&mut self, report: LiveReport, metrics: Option<String>) {
        let s = &mut self.s;
        s.takeovers.extend(report.takeovers.iter().cloned());
        let why = end_reason(&report);
        self.trip_takeover = report.end == LoopEnd::Takeover;
        self.trip_metrics = metrics.clone();
        s.status = format!("trip over: {why}; rate it");
        s.trip = TripPhase::Ended { why };
        s.telemetry.engaged = false;
        s.rating = Some(RatingDialog::default());
        if metrics.is_some() {
            let outcome = Outcome {
                metrics,
                takeover: self.trip_takeover,
                ..Outcome::default()
            };
            let trip = self.s.trip_number;
            self.write_memory(MemoryJob::TripEnded { trip, outcome });
        }
    }

    fn save_rating(&mut self, rating: Option<u8>, words: Option<String>) {
        self.s.rating = None;
        self.s.trip = TripPhase::Done;
        let outcome = Outcome {
            rating,
            feedback: words,
            takeover: self.trip_takeover,
            metrics: self.trip_metrics.clone(),
        };
        // A trip without a request is still a trip the passenger rated.
        let mut unasked = MemoryEntry::new(
            self.trip
                .as_ref()
                .and_then(|t| t.last_instruction.as_deref())
                .unwrap_or("(no request)"),
            &self.s.scene,
            self.s.matrix.matrix,
            "the matrix in force, no request during the trip",
        );
        unasked.scenario = Some(self.scenario.name().to_string());
        unasked.weather = Some(self.s.weather.clone());
        unasked.style = self.s.matrix.style.map(|x| x.to_string());
        let trip = self.s.trip_number;
        self.s.status = "saving the rating ...".into();
        self.write_memory(MemoryJob::Rated {
            trip,
            unasked: Box::new(unasked),
            outcome,
        });
    }

    fn next_trip(&mut self) {
        let s = &mut self.s;
        s.takeovers.clear();
        s.charts = Default::default();
        s.trip_number += 1;
        s.trip = TripPhase::Starting;
        s.status = "engaging".into();
        self.start_trip();
    }

    /// What a key (or a transcript) asks for; false: quit.
    fn act(&mut self, action: Action) -> bool {
        match action {
            Action::Quit => return false,
            Action::EmergencyStop => {
                if let Some(t) = &self.trip {
                    let _ = t.commands.send(LoopCommand::EmergencyStop);
                    self.s.status = "EMERGENCY STOP".into();
                }
            }
            Action::ToggleEngage => {
                if let Some(t) = &self.trip
                    && self.s.telemetry.engaged
                {
                    let _ = t.commands.send(LoopCommand::Disengage);
                    self.s.status = "disengaging: the driver has the car".into();
                } else {
                    self.s.status =
                        "rate the trip first, then Ctrl-E or n engages a new one".into();
                }
            }
            Action::PushToTalk => self.speech.push_to_talk(&mut self.s, &self.events),
            Action::Submit(text) => self.submit(text),
            Action::SaveRating { rating, words } => self.save_rating(rating, words),
            Action::NextTrip => self.next_trip(),
            Action::Heard(text) => {
                if let Some(next) = heard(&mut self.s, text) {
                    return self.act(next);
                }
            }
        }
        true
    }

    /// Everything the background tasks and the terminal report; false: quit.
    fn on_event(&mut self, ev: Event2) -> bool {
        match ev {
            Event2::Term(Event::Key(k)) => {
                if let Some(a) = handle_key(&mut self.s, k) {
                    return self.act(a);
                }
            }
            Event2::Act(a) => return self.act(a),
            Event2::Term(Event::Mouse(m)) => {
                // A click on the title row picks the view under it.
                if m.kind == MouseEventKind::Down(MouseButton::Left) && m.row == 0 {
                    self.s.view = match m.column {
                        0..=10 => View::Passenger,
                        11..=19 => View::Monitor,
                        20..=27 => View::Memory,
                        _ => self.s.view,
                    };
                }
            }
            Event2::Term(_) => {} // resize: the next frame draws at the new size
            Event2::Decided(Ok((d, text))) => self.decided(*d, &text),
            Event2::Partial(so_far) => self.s.show_partial(&so_far),
            Event2::Decided(Err(e)) => {
                self.s.thinking = false;
                self.s
                    .error(format!("no new matrix (the one in force stays): {e}"));
            }
            Event2::SpeechReady(parts) => {
                let (mic, whisper) = *parts;
                self.s.speech = match (&mic, &whisper) {
                    (Ok(m), Ok(_)) => format!("Ctrl-T to talk ({})", m.device_name()),
                    (Err(e), _) | (_, Err(e)) => e.to_string(),
                };
                self.speech.mic = mic.ok();
                self.speech.whisper = whisper.ok().map(|w| Arc::new(std::sync::Mutex::new(w)));
            }
            Event2::SpeechStatus(text) => {
                self.speech.transcribing = false;
                self.s.speech = text;
            }
            Event2::TripOver(b) => {
                let (report, metrics) = *b;
                self.trip_over(report, metrics);
            }
            Event2::ModelLoaded(Ok(m)) => {
                self.s.model = m.name().to_string();
                self.s.status = format!("language model ready: {}", self.s.model);
                self.session.set_model(m);
            }
            Event2::ModelLoaded(Err(e)) => self.s.error(format!(
                "the language model did not load, the built-in model decides: {e}"
            )),
            Event2::Memory(Ok(entries)) => {
                let n = entries.len();
                self.s.memory_recent = entries.into_iter().skip(n.saturating_sub(50)).collect();
            }
            Event2::Memory(Err(e)) => self.s.error(format!("memory: {e}")),
            Event2::Written(Ok(status)) => self.s.status = status,
            Event2::Written(Err(e)) => self.s.error(e),
        }
        true
    }
}

/// Counts the frames drawn each second, for the status line.
struct FrameCounter {
    frames: u32,
    since: std::time::Instant,
}

impl FrameCounter {
    fn drawn(&mut self, s: &mut AppState) {
        self.frames += 1;
        if self.since.elapsed() >= Duration::from_secs(1) {
            s.fps = self.frames as f64 / self.since.elapsed().as_secs_f64();
            self.frames = 0;
            self.since = std::time::Instant::now();
        }
    }
}

/// Runs the co-pilot until the passenger quits. Errors that happen before the
/// screen is up (a missing profile) are returned; later ones are shown.
pub async fn run(cfg: AppConfig) -> Result<(), TuiError> {
    let (tx, mut rx) = mpsc::unbounded_channel::<Event2>();
    let frame_rate = cfg.frame_rate_hz.max(1.0);
    let mut app = App::new(cfg, tx.clone()).await?;
    // Terminal input on its own thread (crossterm's read blocks).
    std::thread::spawn(move || {
        while let Ok(ev) = crossterm::event::read() {
            if tx.send(Event2::Term(ev)).is_err() {
                break;
            }
        }
    });
    app.refresh_memory();
    app.load_language_model();
    app.start_speech();
    let mut terminal = ratatui::init();
    let _ = crossterm::execute!(std::io::stdout(), crossterm::event::EnableMouseCapture);
    app.start_trip();
    if !app.s.status.starts_with("loading") {
        app.s.status = "engaging".into();
    }
    let mut counter = FrameCounter {
        frames: 0,
        since: std::time::Instant::now(),
    };
    let mut frame = tokio::time::interval(Duration::from_secs_f64(1.0 / frame_rate));
    frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let result = loop {
        tokio::select! {
            _ = frame.tick() => {
                app.absorb_telemetry();
                if let Err(e) = terminal.draw(|f| draw(f, &app.s)) {
                    break Err(TuiError::Terminal(e));
                }
                counter.drawn(&mut app.s);
            }
            Some(ev) = rx.recv() => {
                if !app.on_event(ev) {
                    break Ok(());
                }
            }
        }
    };
    // Leaving mid-trip hands the car back to the driver.
    if let Some(t) = &app.trip {
        let _ = t.commands.send(LoopCommand::Disengage);
    }
    let _ = crossterm::execute!(std::io::stdout(), crossterm::event::DisableMouseCapture);
    ratatui::restore();
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The screen's loop keeps its frame rate while the memory writer works
    /// through a queue of LanceDB writes (each a real append to a table).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn frames_keep_coming_while_memory_writes() {
        let dir = tempfile::tempdir().expect("temp dir");
        let embedder = Arc::new(crate::memory::HashEmbedder::shipped().expect("embedder"));
        let store = MemoryStore::open(&dir.path().display().to_string(), embedder)
            .await
            .expect("store");
        let ctx = AppContext::shipped().expect("context");
        let session = Session::new(
            Passenger::new("pat", "Pat"),
            Arc::new(crate::policy::BuiltinModel::shipped().expect("model")),
            ctx.envelope.clone(),
        )
        .with_memory(Some(Arc::new(store)));
        let (events, mut heard) = mpsc::unbounded_channel();
        let writer = spawn_memory_writer(session.clone(), events);
        let m = ctx.envelope.ranges().default_matrix();
        let writes = 100;
        for trip in 0..writes {
            let entry = Box::new(MemoryEntry::new("smooth please", "clear sky", m, "why"));
            writer
                .send(MemoryJob::Remember { trip, entry })
                .expect("writer alive");
        }
        // The screen's side: a 30 Hz interval, counting ticks and how late
        // each came, until the writer has reported every write.
        let mut frame = tokio::time::interval(Duration::from_secs_f64(1.0 / 30.0));
        frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let (mut ticks, mut refreshed, mut worst) = (0u32, 0u32, Duration::ZERO);
        let started = std::time::Instant::now();
        let mut last = std::time::Instant::now();
        while refreshed < writes {
            tokio::select! {
                _ = frame.tick() => {
                    ticks += 1;
                    worst = worst.max(last.elapsed());
                    last = std::time::Instant::now();
                }
                Some(ev) = heard.recv() => match ev {
                    Event2::Memory(Ok(_)) => refreshed += 1,
                    Event2::Written(Err(e)) | Event2::Memory(Err(e)) => panic!("{e}"),
                    _ => {}
                },
            }
        }
        let elapsed = started.elapsed().as_secs_f64();
        let rate = ticks as f64 / elapsed;
        eprintln!("{writes} writes in {elapsed:.2} s; {rate:.1} frames/s, worst gap {worst:?}");
        assert_eq!(
            session
                .memory()
                .expect("store")
                .count("pat")
                .await
                .expect("count"),
            writes as usize
        );
        // A writer that held the loop would let through at most one frame
        // per write: on CI's machine a write took 220 ms (100 in 22.3 s),
        // which caps such a loop near 4.5 frames/s. A free loop there, beside
        // the other 148 unit tests on 2 cores, ran 24.8 frames/s of the 30
        // asked, so the floor is half the screen's rate: far from both, not
        // a speed goal (that is `cargo bench --bench tui`).
        assert!(rate > 15.0, "{rate} frames/s");
        // The worst single gap is the scheduler's as much as ours: alone this
        // test sees ~40 ms, beside the other unit tests 150-190 ms (sessions
        // 17 and CI at session 18's stop), so the bound leaves room for that
        // and still catches a screen frozen for a run of writes.
        assert!(worst < Duration::from_millis(600), "{worst:?}");
    }
}
