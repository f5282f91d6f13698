//! The language-model backend of `PolicyModel`: a GGUF model through
//! llama.cpp reads the system message S, the retrieved history H, the scene
//! (as the built-in analyser describes it) and the instruction I, and answers
//! under a grammar, so every answer is the JSON asked for.

use std::num::NonZeroU32;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use llama_cpp_2::context::LlamaContext;
use llama_cpp_2::context::params::LlamaContextParams;
use llama_cpp_2::llama_backend::LlamaBackend;
use llama_cpp_2::llama_batch::LlamaBatch;
use llama_cpp_2::model::params::LlamaModelParams;
use llama_cpp_2::model::{LlamaChatMessage, LlamaLoraAdapter, LlamaModel};
use llama_cpp_2::mtmd::{
    MtmdBitmap, MtmdContext, MtmdContextParams, MtmdInputText, mtmd_default_marker,
};
use llama_cpp_2::sampling::LlamaSampler;
use llama_cpp_2::token::LlamaToken;
use llama_cpp_2::token::data::LlamaTokenData;
use llama_cpp_2::token::data_array::LlamaTokenDataArray;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::answer::{OutputMode, answer_format, grammar, parse_answer, partial_answer};
use crate::assets::{self, AssetError};
use crate::policy::{
    BuiltinModel, Partial, PolicyError, PolicyInput, PolicyModel, Proposal, Ranges,
};
use crate::scene::SceneDescription;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LlmConfig {
    pub model: String,
    pub context_tokens: u32,
    pub threads: i32,
    pub gpu_layers: u32,
    pub temperature: f32,
    pub seed: u32,
    pub max_answer_tokens: usize,
    pub budget_ms: u64,
    pub mode: OutputMode,
    pub fallback_to_builtin: bool,
    /// A VLM's multimodal projector (GGUF, the `mtmd` path): with it the
    /// model sees the camera frame itself instead of the analyser's words.
    #[serde(default)]
    pub mmproj: Option<String>,
    /// A LoRA adapter GGUF applied on top of the base model (the paper
    /// fine-tunes with LoRA), at `lora_scale`.
    #[serde(default)]
    pub lora: Option<String>,
    #[serde(default = "one")]
    pub lora_scale: f32,
    /// The adapter the compact answer mode (`--model llm`) runs with when
    /// `lora` names none: the project's fine-tune (scripts/train_lm.py),
    /// shipped in assets/llm/.
    #[serde(default)]
    pub tuned_lora: Option<String>,
    /// Labelled training requests put in the prompt, nearest first: for
    /// the zero-shot JSON modes, and for the fine-tuned compact mode.
    #[serde(default)]
    pub few_shot: usize,
    #[serde(default)]
    pub few_shot_tuned: usize,
    /// The labelled instruction sets the fine-tune learns from, relative to
    /// the checkout (`drivetune train lm --export` reads them; never the dev
    /// or sealed set).
    #[serde(default)]
    pub tuned_corpus: Vec<String>,
    /// The sets the language model is measured on: a request of the corpus
    /// that one of them repeats is left out of the fine-tune.
    #[serde(default)]
    pub measured_sets: Vec<String>,
}

/// Where the project's own adapters are shipped (the checkout's assets; a
/// file of the same name in the models folder wins).
const SHIPPED_ADAPTERS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/llm");

fn adapter_path(name: &str) -> PathBuf {
    super::models_or_shipped(name, SHIPPED_ADAPTERS)
}

fn one() -> f32 {
    1.0
}

impl LlmConfig {
    pub fn shipped() -> Result<LlmConfig, AssetError> {
        assets::parse_toml(assets::LLM)
    }

    /// `$DRIVETUNE_MODELS/<model>`, else `models/<model>`.
    pub fn model_path(&self) -> PathBuf {
        super::models_dir().join(&self.model)
    }

    /// Switches to answering in `mode`. The compact answer is what the
    /// project's fine-tune learned, so it runs with that adapter unless
    /// `lora` names another; the JSON modes are the base model zero-shot.
    pub fn use_mode(&mut self, mode: OutputMode) {
        self.mode = mode;
        if mode == OutputMode::Compact && self.lora.is_none() {
            self.lora = self.tuned_lora.clone();
        }
    }

    /// How many labelled examples a prompt in this mode shows.
    pub fn examples_shown(&self) -> usize {
        match self.mode {
            OutputMode::Compact => self.few_shot_tuned,
            OutputMode::Style | OutputMode::Full => self.few_shot,
        }
    }

    /// Shows `k` labelled examples in the prompt of the mode in use.
    pub fn show_examples(&mut self, k: usize) {
        match self.mode {
            OutputMode::Compact => self.few_shot_tuned = k,
            OutputMode::Style | OutputMode::Full => self.few_shot = k,
        }
    }

    /// The shipped fine-tune's path, resolved like any adapter.
    pub fn tuned_lora_path(&self) -> Option<PathBuf> {
        self.tuned_lora.as_deref().map(adapter_path)
    }

    /// The adapter's path: the models folder, else the shipped adapters.
    pub(crate) fn lora_path(&self) -> Option<PathBuf> {
        self.lora.as_deref().map(adapter_path)
    }

    /// The projector's path, resolved like the model's.
    pub(crate) fn mmproj_path(&self) -> Option<PathBuf> {
        self.mmproj.as_ref().map(|m| super::models_dir().join(m))
    }
}

#[derive(Debug, Error)]
pub enum LlmError {
    #[error(
        "language model {0} is missing (run `python3 scripts/fetch_models.py smollm2`, or put your GGUF there and name it in the model config)"
    )]
    Missing(String),
    #[error("language model {path}: {why}")]
    Load { path: String, why: String },
}

/// Where the time of one decision went, ms.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StageTiming {
    pub prompt_ms: f64,
    pub prefill_ms: f64,
    pub decode_ms: f64,
    pub parse_ms: f64,
    /// Prompt tokens prefilled for this decision (the cached prefix excluded).
    pub prompt_tokens: usize,
    pub answer_tokens: usize,
}

/// A context kept between decisions, and the tokens its KV cache holds: the
/// system message is the same every time, so only what changed is prefilled.
struct Session {
    ctx: LlamaContext<'static>,
    cached: Vec<LlamaToken>,
}

impl Session {
    /// Decodes `tokens` into the context, reusing the longest prefix the cache
    /// already holds (at least one token is decoded, for its logits); returns
    /// the batch (logits on its last token) and how many tokens were reused.
    /// Once decoded the tokens are the cache's record, whatever becomes of
    /// an answer: a decision that runs out of its budget must not leave the
    /// next one to prefill everything again (which would overrun it too).
    fn feed(
        &mut self,
        tokens: Vec<LlamaToken>,
        room: usize,
    ) -> Result<(LlamaBatch<'static>, usize), String> {
        let common = self
            .cached
            .iter()
            .zip(&tokens)
            .take_while(|(a, b)| a == b)
            .count()
            .min(tokens.len() - 1);
        self.ctx
            .clear_kv_cache_seq(Some(0), Some(common as u32), None)
            .map_err(|e| e.to_string())?;
        self.cached.clear();
        let mut batch = LlamaBatch::new(room, 1);
        let last = tokens.len() - 1;
        for (i, t) in tokens.iter().enumerate().skip(common) {
            batch
                .add(*t, i as i32, &[0], i == last)
                .map_err(|e| e.to_string())?;
        }
        self.ctx.decode(&mut batch).map_err(|e| e.to_string())?;
        self.cached = tokens;
        Ok((batch, common))
    }
}

pub struct LlmPolicy {
    /// Loaded once and kept for the life of the process (the cached context
    /// borrows it).
    model: &'static LlamaModel,
    /// The image encoder and projector, when the model is a VLM.
    vision: Option<Mutex<MtmdContext>>,
    /// A LoRA adapter set on every context of this model.
    lora: Option<Mutex<LlamaLoraAdapter>>,
    session: Mutex<Option<Session>>,
    cfg: LlmConfig,
    ranges: Ranges,
    path: String,
    fallback: Option<BuiltinModel>,
    /// The corpus the few-shot examples come from, when the mode shows any.
    few_shot: Option<super::examples::FewShot>,
    name: String,
    /// The stages of the latest decision (for `eval` and the screen).
    pub last_timing: Mutex<StageTiming>,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// The path as shown in messages, once it is known to be a file.
fn present(path: &Path) -> Result<String, LlmError> {
    let shown = path.display().to_string();
    if path.is_file() {
        Ok(shown)
    } else {
        Err(LlmError::Missing(shown))
    }
}

impl LlmPolicy {
    pub fn open(path: &Path, cfg: LlmConfig, ranges: Ranges) -> Result<LlmPolicy, LlmError> {
        let shown = present(path)?;
        let backend = super::backend().map_err(|why| LlmError::Load {
            path: shown.clone(),
            why,
        })?;
        let params = LlamaModelParams::default().with_n_gpu_layers(cfg.gpu_layers);
        let mut model =
            LlamaModel::load_from_file(backend, path, &params).map_err(|e| LlmError::Load {
                path: shown.clone(),
                why: e.to_string(),
            })?;
        let lora = match cfg.lora_path() {
            None => None,
            Some(l) => {
                let shown = present(&l)?;
                let adapter = model.lora_adapter_init(&l).map_err(|e| LlmError::Load {
                    path: shown,
                    why: format!("{e} (a LoRA for another base model? see the log)"),
                })?;
                Some(Mutex::new(adapter))
            }
        };
        let model: &'static LlamaModel = Box::leak(Box::new(model));
        let vision = match cfg.mmproj_path() {
            None => None,
            Some(mm) => {
                let shown = present(&mm)?;
                let threads = if cfg.threads > 0 {
                    cfg.threads
                } else {
                    super::default_threads()
                };
                let params = MtmdContextParams {
                    use_gpu: cfg.gpu_layers > 0,
                    print_timings: false,
                    n_threads: threads,
                    ..MtmdContextParams::default()
                };
                let ctx = MtmdContext::init_from_file(&shown, model, &params).map_err(|e| {
                    LlmError::Load {
                        path: shown.clone(),
                        why: format!("{e} (is it the projector of this model?)"),
                    }
                })?;
                if !ctx.support_vision() {
                    return Err(LlmError::Load {
                        path: shown,
                        why: "this projector has no vision encoder".into(),
                    });
                }
                Some(Mutex::new(ctx))
            }
        };
        let fallback = if cfg.fallback_to_builtin {
            BuiltinModel::shipped().ok()
        } else {
            None
        };
        let few_shot = if cfg.examples_shown() > 0 {
            Some(
                super::examples::FewShot::shipped().map_err(|why| LlmError::Load {
                    path: shown.clone(),
                    why: format!("few-shot examples: {why}"),
                })?,
            )
        } else {
            None
        };
        let stem = path
            .file_stem()
            .map_or("llm".into(), |s| s.to_string_lossy().into_owned());
        // A few-shot prompt is another variant of the model: its name says so.
        let shots = match cfg.examples_shown() {
            0 => String::new(),
            k => format!("+{k}shot"),
        };
        Ok(LlmPolicy {
            name: format!("llm:{stem}:{:?}{shots}", cfg.mode).to_lowercase(),
            model,
            vision,
            lora,
            session: Mutex::new(None),
            cfg,
            ranges,
            path: shown,
            fallback,
            few_shot,
            last_timing: Mutex::new(StageTiming::default()),
        })
    }

    /// The chat: S (+ the answer format), then the scene, H and I.
    fn prompt(&self, input: &PolicyInput<'_>, scene: &SceneDescription) -> Result<String, String> {
        let instruction: String = input
            .instruction
            .chars()
            .take(crate::policy::MAX_INSTRUCTION_CHARS)
            .collect();
        let examples = match &self.few_shot {
            Some(fs) if !instruction.trim().is_empty() => super::examples::lines(&fs.nearest(
                &instruction,
                input.scenario,
                self.cfg.examples_shown(),
            )),
            _ => String::new(),
        };
        if self.cfg.mode == OutputMode::Compact {
            // After the scenario's line, which stays in the cache between
            // decisions in one scenario and road.
            let user = super::compact::user(input, scene, &instruction);
            let user = match user.split_once('\n') {
                Some((head, rest)) => format!("{head}\n{examples}{rest}"),
                None => format!("{examples}{user}"),
            };
            return self.chat(super::compact::system().to_string(), user);
        }
        let mut user = if self.sees(input) {
            format!("Camera: {}\n", mtmd_default_marker())
        } else {
            format!("Scene: {}.\n", scene.text)
        };
        user.push_str(&examples);
        if !input.history.is_empty() {
            user.push_str("This passenger's similar past trips:\n");
            for h in input.history.iter().take(5) {
                user.push_str(&format!(
                    "- \"{}\": kp {:.2}, w_steer {:.2}; rating {}{}\n",
                    h.instruction,
                    h.matrix.kp,
                    h.matrix.w_steer,
                    h.rating.map_or("none".to_string(), |r| format!("{r}/5")),
                    h.feedback
                        .as_deref()
                        .map_or(String::new(), |f| format!(", said \"{f}\"")),
                ));
            }
        }
        user.push_str(&format!("Passenger: \"{instruction}\""));
        let system = format!(
            "{}\n\nAnswer with one JSON object only: {}",
            input.system_message,
            answer_format(self.cfg.mode)
        );
        self.chat(system, user)
    }

    /// System and user turn through the model's chat template.
    fn chat(&self, system: String, user: String) -> Result<String, String> {
        let chat = [
            LlamaChatMessage::new("system".into(), system.clone()).map_err(|e| e.to_string())?,
            LlamaChatMessage::new("user".into(), user.clone()).map_err(|e| e.to_string())?,
        ];
        match self.model.chat_template(None) {
            Ok(t) => self
                .model
                .apply_chat_template(&t, &chat, true)
                .map_err(|e| e.to_string()),
            // A base model without a template: a plain transcript.
            Err(_) => Ok(format!("{system}\n\nUser: {user}\nAssistant: ")),
        }
    }

    /// Whether this decision goes through the image path.
    fn sees(&self, input: &PolicyInput<'_>) -> bool {
        self.vision.is_some() && input.frame.is_some()
    }

    /// Generates one grammar-constrained answer within the budget.
    fn generate(
        &self,
        prompt: &str,
        frame: Option<&image::RgbImage>,
        timing: &mut StageTiming,
        partial: Partial<'_>,
    ) -> Result<String, String> {
        let started = Instant::now();
        let run = Answering {
            started,
            timing,
            partial,
        };
        let tokens = self.prompt_tokens(prompt)?;
        let mut guard = self.session()?;
        let session = guard.as_mut().ok_or("no model session")?;
        if let (Some(vision), Some(frame)) = (&self.vision, frame) {
            return self.generate_with_image(session, vision, frame, prompt, run);
        }
        let n_tokens = tokens.len();
        let (mut batch, common) = session.feed(tokens, self.cfg.context_tokens as usize)?;
        run.timing.prompt_tokens = n_tokens - common;
        run.timing.prefill_ms = ms(started.elapsed());
        let last_logits = batch.n_tokens() - 1;
        self.decode_answer(
            &mut session.ctx,
            &mut batch,
            n_tokens as i32,
            last_logits,
            run,
        )
    }

    /// Prefills the prompt every decision under `system_message` begins
    /// with (S, the answer format, the chat template's head), so that the
    /// first decision after loading decodes only what differs from it — the
    /// trip, the scene and the passenger's words — instead of ~900 tokens.
    /// Returns how many tokens went into the cache.
    pub fn prefill(&self, system_message: &str) -> Result<usize, LlmError> {
        let fail = |why: String| LlmError::Load {
            path: self.path.clone(),
            why: format!("prefilling the system message: {why}"),
        };
        let input = PolicyInput {
            instruction: "",
            system_message,
            frame: None,
            scene_hint: None,
            history: &[],
            scenario: None,
        };
        let prompt = self.prompt(&input, &input.scene()).map_err(fail)?;
        let tokens = self.prompt_tokens(&prompt).map_err(fail)?;
        let n_tokens = tokens.len();
        let mut guard = self.session().map_err(fail)?;
        let session = guard
            .as_mut()
            .ok_or_else(|| fail("no model session".into()))?;
        session
            .feed(tokens, self.cfg.context_tokens as usize)
            .map_err(fail)?;
        Ok(n_tokens)
    }

    /// One training example in this model's own tokens: the prompt exactly
    /// as a decision would send it, and `answer` followed by the end of turn
    /// (the fine-tuning script learns from token ids, so it needs no
    /// tokenizer of its own and cannot tokenise differently).
    pub fn example_tokens(
        &self,
        input: &PolicyInput<'_>,
        answer: &str,
    ) -> Result<(Vec<i32>, Vec<i32>), String> {
        let prompt = self.prompt(input, &input.scene())?;
        let ids = |t: Vec<LlamaToken>| t.into_iter().map(|t| t.0).collect::<Vec<i32>>();
        let prompt = ids(self.prompt_tokens(&prompt)?);
        let mut answer = ids(self.model.vocab().tokenize(answer.as_bytes(), false, false));
        answer.push(self.model.vocab().eos().0);
        Ok((prompt, answer))
    }

    /// llama.cpp's greedy continuation of `prompt` (no grammar), `n` tokens:
    /// what the fine-tuning script's own forward pass must reproduce.
    pub fn greedy_tokens(&self, prompt: &[i32], n: usize) -> Result<Vec<i32>, String> {
        let tokens: Vec<LlamaToken> = prompt.iter().map(|t| LlamaToken(*t)).collect();
        let mut guard = self.session()?;
        let session = guard.as_mut().ok_or("no model session")?;
        let n_prompt = tokens.len();
        let (mut batch, _) = session.feed(tokens, self.cfg.context_tokens as usize)?;
        let mut sampler = LlamaSampler::greedy();
        let mut at = batch.n_tokens() - 1;
        let mut out = vec![];
        for pos in (n_prompt..).take(n) {
            let tok = sampler.sample(&session.ctx, at);
            out.push(tok.0);
            batch.clear();
            batch
                .add(tok, pos as i32, &[0], true)
                .map_err(|e| e.to_string())?;
            session.ctx.decode(&mut batch).map_err(|e| e.to_string())?;
            at = batch.n_tokens() - 1;
        }
        // The cache now holds tokens its record does not: start afresh.
        session.cached.clear();
        session
            .ctx
            .clear_kv_cache_seq(Some(0), None, None)
            .map_err(|e| e.to_string())?;
        Ok(out)
    }

    /// The prompt's tokens, refused when they and the longest answer do not
    /// fit the context.
    fn prompt_tokens(&self, prompt: &str) -> Result<Vec<LlamaToken>, String> {
        let tokens = self.model.vocab().tokenize(prompt.as_bytes(), false, true);
        let room = self.cfg.context_tokens as usize;
        if tokens.is_empty() || tokens.len() + self.cfg.max_answer_tokens > room {
            return Err(format!(
                "the prompt is {} tokens; the context holds {room}",
                tokens.len()
            ));
        }
        Ok(tokens)
    }

    /// The model's session, opened on first use (one context, kept with its
    /// cache between decisions).
    fn session(&self) -> Result<std::sync::MutexGuard<'_, Option<Session>>, String> {
        let mut guard = self
            .session
            .lock()
            .map_err(|_| "the model session is poisoned".to_string())?;
        if guard.is_none() {
            let threads = if self.cfg.threads > 0 {
                self.cfg.threads
            } else {
                super::default_threads()
            };
            *guard = Some(self.open_session(super::backend()?, threads)?);
        }
        Ok(guard)
    }

    /// A fresh llama context for the decisions (with the LoRA adapter set).
    fn open_session(&self, backend: &LlamaBackend, threads: i32) -> Result<Session, String> {
        let params = LlamaContextParams::default()
            .with_n_ctx(NonZeroU32::new(self.cfg.context_tokens))
            .with_n_batch(self.cfg.context_tokens)
            .with_n_threads(threads)
            .with_n_threads_batch(threads);
        let mut ctx = self
            .model
            .new_context(backend, params)
            .map_err(|e| e.to_string())?;
        if let Some(lora) = &self.lora {
            let mut adapter = lora.lock().map_err(|_| "the LoRA adapter is poisoned")?;
            ctx.lora_adapter_set(&mut adapter, self.cfg.lora_scale)
                .map_err(|e| format!("setting the LoRA adapter: {e}"))?;
        }
        Ok(Session {
            ctx,
            cached: vec![],
        })
    }

    /// The image path: text and image chunks through mtmd, from an empty
    /// cache (the image's embeddings differ every time).
    fn generate_with_image(
        &self,
        session: &mut Session,
        vision: &Mutex<MtmdContext>,
        frame: &image::RgbImage,
        prompt: &str,
        run: Answering<'_>,
    ) -> Result<String, String> {
        let room = self.cfg.context_tokens as usize;
        session.cached.clear();
        session
            .ctx
            .clear_kv_cache_seq(Some(0), None, None)
            .map_err(|e| e.to_string())?;
        let mut mtmd = vision
            .lock()
            .map_err(|_| "the image encoder is poisoned".to_string())?;
        let bitmap = MtmdBitmap::from_image_data(frame.width(), frame.height(), frame.as_raw())
            .map_err(|e| format!("camera frame: {e}"))?;
        let chunks = mtmd
            .tokenize(
                MtmdInputText {
                    text: prompt.to_string(),
                    add_special: false,
                    parse_special: true,
                },
                &[&bitmap],
            )
            .map_err(|e| format!("tokenising the image prompt: {e}"))?;
        let n = chunks.total_positions() as usize;
        if n + self.cfg.max_answer_tokens > room {
            return Err(format!(
                "the prompt is {n} positions; the context holds {room}"
            ));
        }
        let n_past = chunks
            .eval_chunks(
                &mut mtmd,
                &mut session.ctx,
                0,
                0,
                self.cfg.context_tokens as i32,
                true,
            )
            .map_err(|e| format!("encoding the image prompt: {e}"))?;
        run.timing.prompt_tokens = n;
        run.timing.prefill_ms = ms(run.started.elapsed());
        let mut batch = LlamaBatch::new(room, 1);
        self.decode_answer(&mut session.ctx, &mut batch, n_past, -1, run)
    }

    /// Samples the answer under the grammar from position `n_past`, the
    /// prompt's logits at `logits_at` (-1: the last computed).
    fn decode_answer(
        &self,
        ctx: &mut LlamaContext<'static>,
        batch: &mut LlamaBatch,
        n_past: i32,
        logits_at: i32,
        run: Answering<'_>,
    ) -> Result<String, String> {
        let Answering {
            started,
            timing,
            partial,
        } = run;
        let budget = Duration::from_millis(self.cfg.budget_ms);
        let gbnf = grammar(self.cfg.mode);
        let compact = self.cfg.mode == OutputMode::Compact;
        let grammar_only = || LlamaSampler::grammar(self.model, &gbnf, "root");
        let mut sampler = if compact {
            // Greedy under the grammar (see `greedy_in_grammar`); no
            // repetition penalty: the answer's digits repeat by nature
            // ("0.10 0.10"), and a penalty would change the numbers.
            grammar_only().map_err(|e| e.to_string())?
        } else {
            LlamaSampler::chain_simple([
                grammar_only().map_err(|e| e.to_string())?,
                // Small models loop ("I'm going to go fast, I'm going to go fast, ...").
                LlamaSampler::penalties(self.model.vocab().n_tokens(), 64, 1.3, 0.0, 0.0),
                LlamaSampler::temp(self.cfg.temperature),
                LlamaSampler::dist(self.cfg.seed),
            ])
        };
        let decode_began = Instant::now();
        let mut out = Vec::new();
        let mut at = logits_at;
        for pos in (n_past..).take(self.cfg.max_answer_tokens) {
            let tok = if compact {
                self.greedy_in_grammar(ctx, at, &mut sampler)
            } else {
                sampler.sample(ctx, at)
            };
            if self.model.vocab().is_eog(tok) {
                break;
            }
            out.extend(self.model.vocab().token_to_piece(tok, false, None));
            timing.answer_tokens += 1;
            // A token may end mid-character; the lossy text shows what is whole.
            if let Some(shown) = partial_answer(self.cfg.mode, &String::from_utf8_lossy(&out)) {
                partial(&shown);
            }
            if started.elapsed() > budget {
                timing.decode_ms = ms(decode_began.elapsed());
                return Err(format!(
                    "no answer within the {} ms budget",
                    self.cfg.budget_ms
                ));
            }
            batch.clear();
            batch.add(tok, pos, &[0], true).map_err(|e| e.to_string())?;
            ctx.decode(batch).map_err(|e| e.to_string())?;
            at = batch.n_tokens() - 1;
        }
        timing.decode_ms = ms(decode_began.elapsed());
        String::from_utf8(out).map_err(|_| "the answer is not UTF-8".to_string())
    }

    /// The compact answer's next token: the model's most likely one when
    /// the grammar allows it — checked on that one candidate, not on the
    /// 49 k of the vocabulary, which costs more than the model's own step
    /// for a 135 M model — else the most likely one the grammar allows.
    /// Greedy, because the answer is a decision, not prose.
    fn greedy_in_grammar(
        &self,
        ctx: &LlamaContext<'static>,
        at: i32,
        grammar: &mut LlamaSampler,
    ) -> LlamaToken {
        let logits = ctx.get_logits_ith(at);
        let best = logits
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        let best = LlamaToken(best as i32);
        let mut one = LlamaTokenDataArray::new(
            vec![LlamaTokenData::new(best, logits[best.0 as usize], 0.0)],
            false,
        );
        grammar.apply(&mut one);
        let tok = if one.data[0].logit().is_finite() {
            best
        } else {
            let mut all = ctx.token_data_array_ith(at);
            grammar.apply(&mut all);
            all.data
                .iter()
                .filter(|d| d.logit().is_finite())
                .max_by(|a, b| a.logit().total_cmp(&b.logit()))
                .map_or(self.model.vocab().eos(), |d| d.id())
        };
        grammar.accept(tok);
        tok
    }

    fn try_propose(
        &self,
        input: &PolicyInput<'_>,
        timing: &mut StageTiming,
        partial: Partial<'_>,
    ) -> Result<Proposal, String> {
        let t0 = Instant::now();
        let scene = input.scene();
        let prompt = self.prompt(input, &scene)?;
        timing.prompt_ms = ms(t0.elapsed());
        let frame = if self.sees(input) { input.frame } else { None };
        let text = self.generate(&prompt, frame, timing, partial)?;
        let t1 = Instant::now();
        let answer = parse_answer(&text, self.cfg.mode, &self.ranges, input.scenario)
            .map_err(|e| format!("{e}: {}", around_error(&text, &e.to_string())))?;
        timing.parse_ms = ms(t1.elapsed());
        Ok(Proposal {
            matrix: answer.matrix,
            scene,
            reasoning: answer.reasoning,
            style: answer.style,
            fallback: None,
        })
    }
}

/// One answer under way: when it began (the budget counts from there),
/// where its time goes, and who is told what it says so far.
struct Answering<'a> {
    started: Instant,
    timing: &'a mut StageTiming,
    partial: Partial<'a>,
}

/// The part of an unusable answer worth showing: its start, and the stretch
/// around the column a JSON error names.
fn around_error(text: &str, error: &str) -> String {
    let head: String = text.chars().take(120).collect();
    let column = error
        .rsplit("column ")
        .next()
        .and_then(|c| c.trim().parse::<usize>().ok());
    match column {
        Some(c) if c > 120 => {
            let chars: Vec<char> = text.chars().collect();
            let from = c.saturating_sub(60).min(chars.len());
            let to = (c + 40).min(chars.len());
            format!("{head} ... {}", chars[from..to].iter().collect::<String>())
        }
        _ => head,
    }
}

impl PolicyModel for LlmPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn last_stages(&self) -> Option<serde_json::Value> {
        let t = *self.last_timing.lock().ok()?;
        serde_json::to_value(t).ok()
    }

    fn propose(&self, input: &PolicyInput<'_>) -> Result<Proposal, PolicyError> {
        self.propose_streaming(input, &|_| {})
    }

    fn propose_streaming(
        &self,
        input: &PolicyInput<'_>,
        partial: Partial<'_>,
    ) -> Result<Proposal, PolicyError> {
        let mut timing = StageTiming::default();
        let result = self.try_propose(input, &mut timing, partial);
        if let Ok(mut t) = self.last_timing.lock() {
            *t = timing;
        }
        match result {
            Ok(p) => Ok(p),
            Err(why) => {
                tracing::warn!("{}: {why}", self.path);
                match &self.fallback {
                    Some(b) => {
                        let mut p = b.propose(input)?;
                        p.reasoning = format!(
                            "(The language model failed: {why}. The built-in model decided.) {}",
                            p.reasoning
                        );
                        p.fallback = Some(why);
                        Ok(p)
                    }
                    None => Err(PolicyError::Model(why)),
                }
            }
        }
    }
}
