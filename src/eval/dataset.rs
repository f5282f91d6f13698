//! Fine-tuning data in the paper's shape: each scene paired with aggressive,
//! moderate and conservative instructions and their action matrices, written
//! as chat conversations (system S, user = image + instruction, assistant =
//! the JSON answer) that common VLM fine-tuning tools read.

use serde_json::{Value, json};

use super::Instruction;
use crate::domain::{ScenarioKind, Weather};
use crate::llm::OutputMode;
use crate::policy::{ActionMatrix, Envelope, PolicyInput, PolicyModel, decide, system_message};
use crate::scene::SceneDescription;

/// One shipped frame: its path (as the training tool will see it) and what it shows.
pub struct Frame {
    pub image: String,
    pub scenario: ScenarioKind,
    pub weather: Weather,
}

/// The shipped synthetic frames, `assets/scenes/synthetic_<scenario>_<weather>.jpg`.
pub fn shipped_frames() -> Vec<Frame> {
    let mut out = vec![];
    for s in ScenarioKind::ALL {
        for w in Weather::ALL {
            out.push(Frame {
                image: format!("assets/scenes/synthetic_{s}_{w}.jpg"),
                scenario: s,
                weather: w,
            });
        }
    }
    out
}

/// Up to `n` examples: every frame with every instruction of its scenario,
/// interleaved so that any prefix covers all frames. The answer is the
/// teacher's decision (the built-in model, through the envelope) with the
/// style the instruction is labelled with: where the teacher disagrees with
/// the label, the label's style placement is used instead, so the data
/// teaches the labels.
pub fn examples(
    frames: &[Frame],
    instructions: &[Instruction],
    teacher: &dyn PolicyModel,
    envelope: &Envelope,
    mode: OutputMode,
    n: usize,
) -> Vec<Value> {
    let per_frame: Vec<Vec<&Instruction>> = frames
        .iter()
        .map(|f| {
            instructions
                .iter()
                .filter(|i| i.scenario == f.scenario)
                .collect()
        })
        .collect();
    let longest = per_frame.iter().map(Vec::len).max().unwrap_or(0);
    let mut out = vec![];
    'rounds: for round in 0..longest {
        for (f, list) in frames.iter().zip(&per_frame) {
            if out.len() >= n {
                break 'rounds;
            }
            let Some(ins) = list.get(round) else { continue };
            let scene = SceneDescription::from_weather(f.weather);
            let sys = system_message(
                envelope.ranges(),
                "passenger",
                Some(f.scenario),
                &scene.text,
            );
            let Some((matrix, reasoning)) = labelled_answer(teacher, envelope, ins, f.weather)
            else {
                continue;
            };
            let answer = match mode {
                OutputMode::Full => json!({
                    "reasoning": reasoning, "scene_description": scene.text,
                    "style": ins.style, "matrix": matrix,
                }),
                OutputMode::Style => json!({"reasoning": reasoning, "style": ins.style}),
                OutputMode::Compact => json!(crate::llm::compact_answer(ins.style, &matrix)),
            };
            out.push(json!({
                "messages": [
                    {"role": "system", "content": sys},
                    {"role": "user", "content": [
                        {"type": "image", "image": f.image},
                        {"type": "text", "text": ins.text},
                    ]},
                    {"role": "assistant", "content": answer.to_string()},
                ],
                "images": [f.image],
                "meta": {"scenario": f.scenario, "weather": f.weather.to_string(),
                         "level": ins.level, "style": ins.style},
            }));
        }
    }
    out
}

/// What the data teaches for one instruction in one weather: the teacher's
/// decision (the built-in model, through the envelope) where it agrees with
/// the instruction's label, else the label's style placed at the middle of
/// its bands, so the data teaches the labels. `None` when the teacher fails.
pub fn labelled_answer(
    teacher: &dyn PolicyModel,
    envelope: &Envelope,
    ins: &Instruction,
    weather: Weather,
) -> Option<(ActionMatrix, String)> {
    let scene = SceneDescription::from_weather(weather);
    let sys = system_message(
        envelope.ranges(),
        "passenger",
        Some(ins.scenario),
        &scene.text,
    );
    let input = PolicyInput {
        instruction: &ins.text,
        system_message: &sys,
        frame: None,
        scene_hint: Some(scene),
        history: &[],
        scenario: Some(ins.scenario),
    };
    let d = decide(
        teacher,
        envelope,
        &envelope.ranges().default_matrix(),
        &input,
    )
    .ok()?;
    Some(if d.style == ins.style {
        (d.matrix, d.reasoning)
    } else {
        (
            envelope
                .ranges()
                .style_matrix(ins.style, Some(ins.scenario), 0.5),
            format!("The passenger's words call for a {} ride.", ins.style),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::BuiltinModel;

    #[test]
    fn examples_cover_every_frame_and_teach_the_labels() {
        let text = crate::assets::DEV_INSTRUCTIONS.1;
        let ins = crate::eval::parse_instructions("dev", text).unwrap();
        let env = Envelope::shipped().unwrap();
        let frames = shipped_frames();
        let ex = examples(
            &frames,
            &ins,
            &BuiltinModel::shipped().unwrap(),
            &env,
            OutputMode::Full,
            45,
        );
        assert_eq!(ex.len(), 45);
        let images: std::collections::BTreeSet<_> = ex
            .iter()
            .map(|e| e["images"][0].as_str().unwrap().to_string())
            .collect();
        assert_eq!(images.len(), 15, "the first 45 cover all 15 frames");
        for e in &ex {
            assert!(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join(e["images"][0].as_str().unwrap())
                    .exists()
            );
            let answer: Value =
                serde_json::from_str(e["messages"][2]["content"].as_str().unwrap()).unwrap();
            assert_eq!(answer["style"], e["meta"]["style"]);
            let m: crate::policy::ActionMatrix =
                serde_json::from_value(answer["matrix"].clone()).unwrap();
            assert!(env.contains(&m));
        }
        // Asking for more than exist gives all of them, once.
        let all = examples(
            &frames,
            &ins,
            &BuiltinModel::shipped().unwrap(),
            &env,
            OutputMode::Style,
            1_000_000,
        );
        let expected: usize = frames
            .iter()
            .map(|f| ins.iter().filter(|i| i.scenario == f.scenario).count())
            .sum();
        assert_eq!(all.len(), expected);
    }
}
