//! A dataset of many bodies: each training take on a seeded subset of the training bodies, each
//! test take on every test body and nothing else; the windows are the ones a build on every body
//! gives for the same take and body.

use std::path::Path;

use motion_data::*;

mod common;
use common::character;

fn takes() -> Vec<TakeSource> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap/cmu");
    list_takes(&dir).unwrap().into_iter().take(8).collect()
}

fn config(bodies: BodyPlan) -> BuildConfig {
    BuildConfig {
        test_fraction: 0.25,
        layout: Layout::Sequences,
        bodies,
        ..BuildConfig::default()
    }
}

#[test]
fn test_takes_go_to_the_test_bodies_only_and_training_takes_to_a_seeded_subset() {
    let takes = takes();
    let characters: Vec<_> = ["slim", "heavy", "average", "tall"]
        .into_iter()
        .map(character)
        .collect();
    let plan = BodyPlan {
        per_take: Some(2),
        test_prefix: Some("ta".into()),
    };
    let source = SourceTakes {
        name: "cmu".into(),
        takes: takes.clone(),
        map: JointMap::cmu(),
    };
    let planned = planned_jobs(
        std::slice::from_ref(&source),
        &characters,
        &config(plan.clone()),
    )
    .unwrap();
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let built = build(
        &takes,
        &characters,
        &JointMap::cmu(),
        &config(plan.clone()),
        &|| {
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        },
    )
    .unwrap();
    assert_eq!(calls.into_inner(), planned);
    let all = build(
        &takes,
        &characters,
        &JointMap::cmu(),
        &config(BodyPlan::default()),
        &|| (),
    )
    .unwrap();
    let tall = 3;
    for dataset in [&built.plain, &built.morph] {
        assert_eq!(dataset.manifest.bodies, plan);
        let mut bodies_of_take = std::collections::BTreeMap::<u32, Vec<u32>>::new();
        for w in 0..dataset.n_windows() {
            let entry = bodies_of_take.entry(dataset.take[w]).or_default();
            if !entry.contains(&dataset.character[w]) {
                entry.push(dataset.character[w]);
            }
            let test = dataset.split_of(w) == Split::Test;
            assert_eq!(test, dataset.character[w] == tall, "window {w}");
        }
        let mut pairs = std::collections::BTreeSet::new();
        for (take, bodies) in &bodies_of_take {
            let split = dataset.manifest.takes[*take as usize].split;
            match split {
                Split::Test => assert_eq!(bodies, &[tall]),
                Split::Train => {
                    assert_eq!(bodies.len(), 2, "take {take}: {bodies:?}");
                    pairs.insert(bodies.clone());
                }
            }
        }
        assert!(
            pairs.len() > 1,
            "every training take drew the same bodies: {pairs:?}"
        );
        assert!(
            bodies_of_take.values().any(|b| b == &[tall]),
            "no test take"
        );
    }
    // Each window is the one the build on every body has for its take, body and start.
    let whole = &all.morph;
    for w in 0..built.morph.n_windows() {
        let same = (0..whole.n_windows())
            .find(|&v| {
                whole.take[v] == built.morph.take[w]
                    && whole.character[v] == built.morph.character[w]
                    && whole.start[v] == built.morph.start[w]
            })
            .unwrap_or_else(|| panic!("window {w} is not in the build on every body"));
        assert_eq!(built.morph.wrapped_window(w), whole.wrapped_window(same));
    }
    // Written and read back, the plan stays in the manifest.
    let dir = tempfile::tempdir().unwrap();
    built.morph.write(&dir.path().join("morph")).unwrap();
    let read = Dataset::read(&dir.path().join("morph")).unwrap();
    assert_eq!(read.manifest.bodies, plan);
    assert_eq!(read, built.morph);
}

#[test]
fn a_body_plan_that_cannot_be_drawn_is_refused_naming_why() {
    let takes = takes();
    let characters: Vec<_> = ["slim", "heavy"].into_iter().map(character).collect();
    for (plan, says) in [
        (
            BodyPlan {
                per_take: Some(3),
                test_prefix: None,
            },
            "per_take = 3",
        ),
        (
            BodyPlan {
                per_take: Some(0),
                test_prefix: None,
            },
            "per_take = 0",
        ),
        (
            BodyPlan {
                per_take: None,
                test_prefix: Some("test-".into()),
            },
            "test_prefix 'test-'",
        ),
        (
            BodyPlan {
                per_take: None,
                test_prefix: Some("".into()),
            },
            "leave some to train on",
        ),
    ] {
        let Err(err) = build(&takes, &characters, &JointMap::cmu(), &config(plan), &|| ()) else {
            panic!("the plan was drawn: {says}");
        };
        let err = err.to_string();
        assert!(err.contains(says), "{err}");
    }
}
