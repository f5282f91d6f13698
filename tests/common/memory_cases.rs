//! Memory behaviour that must hold wherever the memory lives: run by
//! tests/memory.rs on a local directory and by tests/memory_s3.rs on a real
//! S3 store (SeaweedFS), unchanged.
#![allow(dead_code)]

use drivetune::domain::ScenarioKind;
use drivetune::memory::{MemoryEntry, MemoryError, MemoryStore, Outcome};
use drivetune::policy::{BuiltinModel, Envelope, PolicyInput, Ranges, decide, system_message};

pub fn entry(instruction: &str, t: i64) -> MemoryEntry {
    let mut e = MemoryEntry::new(
        instruction,
        "sunny day, dry road",
        Ranges::shipped().unwrap().default_matrix(),
        "because",
    );
    e.created_at_ms = t;
    e
}

pub async fn every_field_round_trips(s: &MemoryStore) {
    let mut e = entry("take the turn slowly, it's icy", 1_700_000_000_123);
    e.scenario = Some("left_turn".into());
    e.weather = Some("snow".into());
    e.style = Some("conservative".into());
    e.matrix.kp = 0.41;
    e.matrix.w_steer = 7.5;
    e.reasoning = "snow: gentle; the passenger asked for 'slowly'".into();
    e.rating = Some(4);
    e.feedback = Some("fine, but 'a bit' slow".into());
    e.takeover = true;
    e.metrics = Some(r#"{"trip_time":12.8}"#.into());
    let plain = entry("hurry up", 1_700_000_000_200);
    s.add("alex", &[e.clone(), plain.clone()]).await.unwrap();
    let back = s.entries("alex").await.unwrap();
    assert_eq!(back, vec![e.clone(), plain.clone()]);
    assert_eq!(s.get("alex", &e.id).await.unwrap(), Some(e.clone()));

    // After the trip: the rating and words land on that row only.
    s.record_outcome(
        "alex",
        &plain.id,
        &Outcome {
            rating: Some(2),
            feedback: Some("too aggressive, it's my back".into()),
            takeover: false,
            metrics: Some("{}".into()),
        },
    )
    .await
    .unwrap();
    let rated = s.get("alex", &plain.id).await.unwrap().unwrap();
    assert_eq!(rated.rating, Some(2));
    assert_eq!(
        rated.feedback.as_deref(),
        Some("too aggressive, it's my back")
    );
    assert_eq!(s.get("alex", &e.id).await.unwrap(), Some(e));
    assert!(matches!(
        s.record_outcome(
            "alex",
            &plain.id,
            &Outcome {
                rating: Some(9),
                ..Outcome::default()
            }
        )
        .await,
        Err(MemoryError::BadRating(9))
    ));
    assert!(matches!(
        s.record_outcome("alex", "0000", &Outcome::default()).await,
        Err(MemoryError::NoEntry { .. })
    ));
}

pub async fn retrieval_returns_the_closest_instructions_first(s: &MemoryStore) {
    let texts = [
        "the turn was too sharp",
        "hurry, I'm going to be late",
        "I feel sick, please drive gently",
        "watch out for the cyclists",
        "can you brake earlier next time",
    ];
    let entries: Vec<_> = texts
        .iter()
        .enumerate()
        .map(|(i, t)| entry(t, i as i64))
        .collect();
    s.add("demo", &entries).await.unwrap();
    let got = s
        .retrieve("demo", "I'm late for work", None, 3)
        .await
        .unwrap();
    assert_eq!(got.len(), 3);
    assert_eq!(got[0].entry.instruction, "hurry, I'm going to be late");
    let turn = got
        .iter()
        .position(|r| r.entry.instruction == "the turn was too sharp");
    assert!(turn.is_none_or(|p| p > 0));
    assert!(got.windows(2).all(|w| w[0].similarity >= w[1].similarity));
    // Filtered by scenario: only that scenario's entries come back.
    let mut turn_entry = entry("slow down in the turn", 10);
    turn_entry.scenario = Some("left_turn".into());
    s.add("demo", &[turn_entry.clone()]).await.unwrap();
    let only = s
        .retrieve("demo", "I'm late", Some("left_turn"), 3)
        .await
        .unwrap();
    assert_eq!(only.len(), 1);
    assert_eq!(only[0].entry.id, turn_entry.id);
    assert!(
        s.retrieve("demo", "x", Some("left' OR '1'='1"), 3)
            .await
            .is_err()
    );
    // A passenger without a memory simply has no history.
    assert!(
        s.retrieve("nobody", "I'm late", None, 3)
            .await
            .unwrap()
            .is_empty()
    );
}

pub async fn passengers_never_see_each_other(s: &MemoryStore) {
    s.add("alex", &[entry("alex's secret route", 1)])
        .await
        .unwrap();
    s.add("sam", &[entry("sam likes it fast", 2)])
        .await
        .unwrap();
    let alex = s.entries("alex").await.unwrap();
    assert_eq!(alex.len(), 1);
    assert_eq!(alex[0].instruction, "alex's secret route");
    let found = s
        .retrieve("sam", "alex's secret route", None, 5)
        .await
        .unwrap();
    assert!(
        found
            .iter()
            .all(|r| r.entry.instruction == "sam likes it fast")
    );
    for bad in [
        "../alex",
        "alex/../sam",
        "..",
        "a b",
        "",
        "a%2fb",
        "/etc/passwd",
        "alex\\..\\sam",
    ] {
        assert!(
            matches!(s.entries(bad).await, Err(MemoryError::BadName { .. })),
            "{bad}"
        );
    }
    // Forgetting one passenger leaves the other alone.
    assert_eq!(s.forget("alex", None).await.unwrap(), 1);
    assert!(s.entries("alex").await.unwrap().is_empty());
    assert_eq!(s.entries("sam").await.unwrap().len(), 1);
    let mut names = s.passengers().await.unwrap();
    names.sort();
    assert_eq!(names, vec!["sam".to_string()]);
}

pub async fn three_complaints_make_the_next_similar_decision_more_conservative(s: &MemoryStore) {
    let ranges = Ranges::shipped().unwrap();
    let envelope = Envelope::shipped().unwrap();
    let model = BuiltinModel::shipped().unwrap();
    let sys = system_message(&ranges, "worried", Some(ScenarioKind::LeftTurn), "sunny");
    for i in 0..3 {
        let mut e = entry("hurry up, I'm late", i);
        e.scenario = Some("left_turn".into());
        e.rating = Some(2);
        e.feedback = Some("that was too aggressive".into());
        s.add("worried", &[e]).await.unwrap();
    }
    let ask = "I'm late, please hurry";
    let history: Vec<_> = s
        .retrieve("worried", ask, Some("left_turn"), 3)
        .await
        .unwrap()
        .iter()
        .map(|r| r.entry.to_history())
        .collect();
    assert_eq!(history.len(), 3);
    let decide_with = |h: &[drivetune::policy::HistoryEntry]| {
        decide(
            &model,
            &envelope,
            &ranges.default_matrix(),
            &PolicyInput {
                instruction: ask,
                system_message: &sys,
                frame: None,
                scene_hint: None,
                history: h,
                scenario: Some(ScenarioKind::LeftTurn),
            },
        )
        .unwrap()
    };
    let fresh = decide_with(&[]);
    let remembered = decide_with(&history);
    assert!(
        remembered.matrix.kp < fresh.matrix.kp,
        "{:?} vs {:?}",
        remembered.matrix,
        fresh.matrix
    );
    assert!(
        remembered.style < fresh.style,
        "{:?} vs {:?}",
        remembered.style,
        fresh.style
    );
}
