//! The experiments library end to end on small data: one run (scale protocol resume, the
//! overfitting guard, epoch resume and mismatch), the splits, and a tiny ablation.

mod common;

use std::path::PathBuf;

use experiments::ablation::{Plan, SWAP};
use experiments::{
    best_epoch, load_dataset, make_splits, stopped_early, train_run, BaseChoice, EpochOptions,
    Protocol, RunSpec, ScaleOptions, Schedule, Silent, Splits, TrainOptions,
};
use tokens::{TokenConfig, TokenDesign};

fn tiny_arch() -> TrainOptions {
    TrainOptions {
        d_model: 16,
        layers: 1,
        heads: 2,
        d_ff: 32,
        batch_size: 8,
        learning_rate: 1e-3,
        base: BaseChoice::Cubic,
        // The synthetic skeleton has no left-right pairs (the mirror is tested on real
        // data in motion-data's tests).
        mirror: false,
        dropout: 0.1,
        precision: kernels::Precision::Fp32,
        radius_input: tokens::RadiusInput::Absolute,
        relative_input: false,
        framing: tokens::Framing::World,
        std_floor_deg: 0.0,
    }
}

fn tiny_scale() -> ScaleOptions {
    ScaleOptions {
        steps: 30,
        warmup: 5,
        eval_every: 10,
        final_lr_ratio: 0.05,
        ..ScaleOptions::default()
    }
}

fn tiny_epochs(epochs: usize) -> EpochOptions {
    EpochOptions {
        epochs,
        patience: 20,
        reverse: true,
    }
}

/// The trainer can still learn: 32 real windows (embedded CMU takes on one body) fitted to
/// at most 30% of their base's loss in 800 steps. Guards against a recipe or a
/// kernel change that silently stops the encoder from fitting anything.
#[test]
fn the_trainer_overfits_32_real_windows() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut takes = motion_data::list_takes(&root.join("fixtures/mocap/cmu")).unwrap();
    takes.retain(|t| t.id.starts_with("005_"));
    let (character, _) = rig_proxy::load_character(
        &root.join("fixtures/characters/slim.glb"),
        &Default::default(),
    )
    .unwrap();
    let config = motion_data::BuildConfig {
        test_fraction: 0.0,
        ..Default::default()
    };
    let built = motion_data::build(
        &takes,
        &[character],
        &motion_data::JointMap::cmu(),
        &config,
        &|| {},
    )
    .unwrap();
    let dataset = built.plain;
    let windows: Vec<usize> = (0..dataset.n_windows())
        .filter(|&w| dataset.split_of(w) == motion_data::Split::Train)
        .take(32)
        .collect();
    assert_eq!(windows.len(), 32);
    let splits = Splits {
        train: windows.clone(),
        val: windows,
        test: Vec::new(),
    };
    let dir = tempfile::tempdir().unwrap();
    let spec = RunSpec {
        dataset: &dataset,
        splits: &splits,
        tokens: TokenConfig {
            design: TokenDesign::TimeBone,
            radius: true,
        },
        seed: 0,
        options: TrainOptions {
            d_model: 64,
            layers: 2,
            heads: 4,
            d_ff: 128,
            batch_size: 32,
            mirror: false,
            dropout: 0.0,
            ..tiny_arch()
        },
        schedule: Schedule::Scale(ScaleOptions {
            steps: 800,
            warmup: 20,
            eval_every: 800,
            final_lr_ratio: 0.05,
            ..tiny_scale()
        }),
        out: dir.path().to_path_buf(),
        resume: false,
        label: "overfit".into(),
    };
    let result = train_run(&spec, &Silent).unwrap();
    let base = result.history[0].val_loss;
    let fitted = result.history.last().unwrap().val_loss;
    assert!(
        fitted <= 0.3 * base,
        "32 windows fitted to {fitted} against their base's {base}"
    );
}

#[test]
fn a_scale_run_interrupted_and_resumed_ends_where_an_uninterrupted_one_does() {
    scale_run_resumes(0.0);
}

/// The same with the position term in the loss: its configuration survives the resume.
#[test]
fn a_scale_run_with_the_position_loss_resumes_where_it_stopped() {
    scale_run_resumes(0.5);
}

fn scale_run_resumes(position_loss: f32) {
    let dataset = eval::synthetic_dataset(8, 3);
    let splits = make_splits(&dataset, Protocol::Scale, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let tokens = TokenConfig {
        design: TokenDesign::TimeBone,
        radius: true,
    };
    let spec = |out: &str, stop_at: Option<usize>, resume: bool| RunSpec {
        dataset: &dataset,
        splits: &splits,
        tokens,
        seed: 3,
        options: tiny_arch(),
        schedule: Schedule::Scale(ScaleOptions {
            stop_at,
            position_loss,
            ..tiny_scale()
        }),
        out: dir.path().join(out),
        resume,
        label: "scale".into(),
    };
    let whole = train_run(&spec("whole", None, false), &Silent).unwrap();
    let first = train_run(&spec("split", Some(17), false), &Silent).unwrap();
    assert_eq!(first.history.last().unwrap().epoch, 17);
    let resumed = train_run(&spec("split", None, true), &Silent).unwrap();
    // Step 0 is the base; the schedule and the batches depend only on the step.
    assert_eq!(whole.history[0].epoch, 0);
    assert_eq!(whole.history.last().unwrap().epoch, 30);
    let last = |h: &[training::EpochLog]| h.last().unwrap().val_loss;
    assert_eq!(last(&whole.history), last(&resumed.history));
    let log = std::fs::read_to_string(dir.path().join("whole/log.csv")).unwrap();
    assert!(log.starts_with("step,"), "{log}");
    assert_eq!(log.lines().count(), 1 + 4, "{log}");
    assert!(dir.path().join("whole/curves.png").exists());
    // Gradient norms per layer on the step before each validation (10, 20, 30).
    let norms = std::fs::read_to_string(dir.path().join("whole/gradient_norms.csv")).unwrap();
    let lines: Vec<&str> = norms.lines().collect();
    assert!(
        lines[0].starts_with("step,") && lines[0].contains("layers.0"),
        "{norms}"
    );
    let steps: Vec<&str> = lines[1..]
        .iter()
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(steps, ["10", "20", "30"], "{norms}");
    for line in &lines[1..] {
        for cell in line.split(',').skip(1) {
            let norm: f32 = cell.parse().unwrap();
            assert!(norm.is_finite() && norm >= 0.0, "{line}");
        }
    }
    // Where each interval's time went; the resumed run keeps the intervals of its part before the stop.
    let intervals = |run: &str| -> Vec<(usize, usize)> {
        let timings =
            experiments::read_timings(&dir.path().join(run).join(experiments::TIMING_FILE));
        for t in &timings {
            // Microseconds are written; a tiny batch may take less.
            assert!(t.train_s > 0.0 && t.batch_s >= 0.0, "{t:?}");
            assert!(t.validation_s >= 0.0 && t.checkpoint_s > 0.0, "{t:?}");
            assert!((0.0..1.0).contains(&t.batch_share()), "{t:?}");
        }
        timings.iter().map(|t| (t.step, t.steps)).collect()
    };
    assert_eq!(intervals("whole"), [(10, 10), (20, 10), (30, 10)]);
    assert_eq!(intervals("split"), [(10, 10), (17, 7), (20, 3), (30, 10)]);
    // The resumed run kept its loss.
    let state: training::TrainerState = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("split/last").join(training::TRAINER_FILE))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(
        state.train.position_loss.map(|p| p.weight),
        (position_loss > 0.0).then_some(position_loss)
    );
}

/// `--radius-input over-length` reaches the checkpoint, and a run trained with one measure is
/// neither reused nor resumed as the other.
#[test]
fn the_radius_input_is_kept_and_checked_on_reuse_and_resume() {
    let dataset = eval::synthetic_dataset(8, 3);
    let splits = make_splits(&dataset, Protocol::Scale, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let spec = |radius_input, resume| {
        let options = TrainOptions {
            radius_input,
            ..tiny_arch()
        };
        let scale = ScaleOptions {
            steps: 10,
            ..tiny_scale()
        };
        common::one_token_scale(
            &dataset,
            &splits,
            1,
            options,
            scale,
            dir.path().join("run"),
            resume,
        )
    };
    let ratio = tokens::RadiusInput::OverLength;
    let result = train_run(&spec(ratio, false), &Silent).unwrap();
    assert_eq!(result.best.config.normalisation.radius_input, ratio);
    assert!(experiments::finished_run(&spec(ratio, false)).is_some());
    let absolute = tokens::RadiusInput::Absolute;
    assert!(experiments::finished_run(&spec(absolute, false)).is_none());
    let Err(err) = train_run(&spec(absolute, true), &Silent) else {
        panic!("an over-length run resumed as an absolute one");
    };
    assert!(
        format!("{err:#}").contains("radius-input over-length"),
        "{err:#}"
    );
    // A folder from before recipes is checked on what its checkpoint records.
    std::fs::remove_file(spec(ratio, false).out.join(experiments::RECIPE_FILE)).unwrap();
    assert!(experiments::finished_run(&spec(ratio, false)).is_some());
    assert!(experiments::finished_run(&spec(absolute, false)).is_none());
    let Err(err) = train_run(&spec(absolute, true), &Silent) else {
        panic!("an over-length run without a recipe resumed as an absolute one");
    };
    assert!(
        format!("{err:#}").contains("radius-input over-length"),
        "{err:#}"
    );
}

/// `--framing heading` reaches the checkpoint (and so predict), and a run trained in one frame
/// is neither reused nor resumed in the other.
#[test]
fn the_framing_is_kept_and_checked_on_reuse_and_resume() {
    let dataset = eval::synthetic_dataset(8, 3);
    let splits = make_splits(&dataset, Protocol::Scale, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let spec = |framing, resume| {
        let options = TrainOptions {
            framing,
            ..tiny_arch()
        };
        let scale = ScaleOptions {
            steps: 10,
            ..tiny_scale()
        };
        common::one_token_scale(
            &dataset,
            &splits,
            1,
            options,
            scale,
            dir.path().join("run"),
            resume,
        )
    };
    let heading = tokens::Framing::Heading;
    let result = train_run(&spec(heading, false), &Silent).unwrap();
    assert_eq!(result.best.config.normalisation.framing, heading);
    assert!(experiments::finished_run(&spec(heading, false)).is_some());
    let world = tokens::Framing::World;
    assert!(experiments::finished_run(&spec(world, false)).is_none());
    let Err(err) = train_run(&spec(world, true), &Silent) else {
        panic!("a heading-frame run resumed in the world frame");
    };
    assert!(format!("{err:#}").contains("framing heading"), "{err:#}");
    // A folder from before recipes is checked on what its checkpoint records.
    std::fs::remove_file(spec(heading, false).out.join(experiments::RECIPE_FILE)).unwrap();
    assert!(experiments::finished_run(&spec(world, false)).is_none());
}

#[test]
fn a_tiny_ablation_writes_its_tables() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synthetic");
    eval::synthetic_dataset(8, 2).write(&data).unwrap();
    let plan = Plan {
        dataset: data.clone(),
        characters: PathBuf::from("fixtures/characters"),
        schedule: Schedule::Full(tiny_epochs(2)),
        seeds: 2,
        // Time-Bone-token with one seed: per-design seed counts.
        seeds_of: vec![(TokenDesign::TimeBone, 1)],
        designs: vec![TokenDesign::One, TokenDesign::TimeBone],
        radius: None,
        holdout_character: None,
        leave_out_source: None,
        test_source: None,
        test_character: None,
        test_windows: None,
        swap: (SWAP.0.into(), SWAP.1.into()),
        quick: false,
        reuse: false,
        out: Some(dir.path().join("results")),
        runs: Some(dir.path().join("runs")),
        options: tiny_arch(),
    };
    let report = experiments::ablation::run(&plan, &Silent).unwrap();
    assert_eq!(report.section, "ablation-full-synthetic");
    let md = std::fs::read_to_string(dir.path().join("results/ablation-full.md")).unwrap();
    assert!(
        md.contains("| One-token + radius |") && md.contains("SLERP baseline"),
        "{md}"
    );
    assert!(
        report
            .summary
            .protocol
            .contains("one-token 2, time-bone-token 1"),
        "{}",
        report.summary.protocol
    );
    let csv = std::fs::read_to_string(dir.path().join("results/ablation-full.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 4 + 3,
        "header, 4 models, 3 baselines"
    );
    assert!(dir
        .path()
        .join("results/curves-one-radius-full.png")
        .exists());
    // The swap report: a row per configuration with radius, measured on heavy's windows.
    assert!(
        report.markdown.contains("Radius swap ("),
        "{}",
        report.markdown
    );
    assert!(
        report.markdown.contains("| One-token + radius | "),
        "{}",
        report.markdown
    );
    let swap: eval::SwapReport = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("results/ablation-full-swap.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(swap.rows.len(), 2);
    // Two seeds of One-token, one of Time-Bone-token.
    assert_eq!(swap.rows[0].measures.len(), 2);
    assert_eq!(swap.rows[1].measures.len(), 1);
    assert!(swap.rows.iter().all(|r| r
        .measures
        .iter()
        .all(|m| m.own_deg.is_finite() && m.swapped_deg.is_finite())));
    assert_eq!(swap.heavy, "heavy");
    // Per test body: every model and curve on each body, the truth's penetration last; the
    // bodies' windows add up to the test windows, and each body's errors are its own.
    let bodies: eval::BodyReport = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("results/ablation-full-bodies.json")).unwrap(),
    )
    .unwrap();
    assert!(bodies.bodies.len() >= 2, "{:?}", bodies.bodies);
    let n_test = report.summary.rows[0].position_cm.n;
    assert_eq!(n_test, 2, "two seeds");
    assert_eq!(
        bodies.rows.len(),
        4 + 3 + 1,
        "4 models, 3 curves, the truth"
    );
    assert_eq!(bodies.rows.last().unwrap().name, eval::TRUTH_ROW);
    let slerp = bodies
        .rows
        .iter()
        .find(|r| r.name == "SLERP baseline")
        .unwrap();
    let overall = report
        .summary
        .rows
        .iter()
        .find(|r| r.name == "SLERP baseline")
        .unwrap()
        .position_cm
        .mean;
    let windows: Vec<f64> = bodies.bodies.iter().map(|b| b.windows as f64).collect();
    let weighted: f64 = slerp
        .position_cm
        .iter()
        .zip(&windows)
        .map(|(p, w)| p.mean * w)
        .sum::<f64>()
        / windows.iter().sum::<f64>();
    assert!(
        (weighted - overall).abs() < 1e-6 * overall.max(1.0),
        "the bodies' window-weighted mean is the whole table's: {weighted} against {overall}"
    );
    assert!(
        report.markdown.contains("Per test body"),
        "{}",
        report.markdown
    );
    // Another pair named: the same runs (reused) give the swap of those bodies.
    let reversed = Plan {
        swap: ("slim".into(), "heavy".into()),
        reuse: true,
        ..plan
    };
    experiments::ablation::run(&reversed, &Silent).unwrap();
    let swap: eval::SwapReport = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("results/ablation-full-swap.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(swap.heavy, "slim");
    let log = std::fs::read_to_string(dir.path().join("runs/one-radius-seed1/log.csv")).unwrap();
    assert_eq!(log.lines().count(), 3);
    assert!(!dir.path().join("runs/time-bone-radius-seed1").exists());
}

#[test]
fn early_stopping_counts_epochs_since_the_best_validation_loss() {
    let log = |val: &[f32]| -> Vec<training::EpochLog> {
        val.iter()
            .enumerate()
            .map(|(i, &v)| training::EpochLog {
                epoch: i + 1,
                train_loss: 1.0,
                val_loss: v,
                seconds: 0.0,
            })
            .collect()
    };
    let history = log(&[0.5, 0.3, 0.4, 0.35, 0.3]);
    // Best at epoch 2 (a tie later is not an improvement): 3 epochs since.
    assert!(stopped_early(&history, 3));
    assert!(!stopped_early(&history, 4));
    assert!(!stopped_early(&history, 0));
    assert_eq!(best_epoch(&history), 2);
    assert!(!stopped_early(&log(&[f32::NAN; 5]), 1));
    assert_eq!(best_epoch(&log(&[f32::NAN; 5])), 5);
}

#[test]
fn holdout_and_resume_and_mismatch() {
    let dataset = eval::synthetic_dataset(8, 2);
    let splits = make_splits(&dataset, Protocol::Paper, Some("heavy")).unwrap();
    assert!(splits.test.iter().all(|&w| dataset.character[w] == 1));
    assert!(splits
        .train
        .iter()
        .chain(&splits.val)
        .all(|&w| dataset.character[w] == 0));
    assert!(make_splits(&dataset, Protocol::Full, Some("nobody")).is_err());
    let full = make_splits(&dataset, Protocol::Full, None).unwrap();
    assert!(!full.val.is_empty() && full.train.len() > splits.train.len());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let bone = |radius: bool, epochs: usize, resume: bool| RunSpec {
        dataset: &dataset,
        splits: &full,
        tokens: TokenConfig {
            design: TokenDesign::Bone,
            radius,
        },
        seed: 0,
        options: tiny_arch(),
        schedule: Schedule::Full(tiny_epochs(epochs)),
        out: out.clone(),
        resume,
        label: "bone".into(),
    };
    train_run(&bone(true, 1, false), &Silent).unwrap();
    let resumed = train_run(&bone(true, 2, true), &Silent).unwrap();
    assert_eq!(resumed.history.len(), 2);
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 3, "{log}");
    let Err(err) = train_run(&bone(false, 3, true), &Silent) else {
        panic!("a bone-radius checkpoint resumed without radius");
    };
    assert!(format!("{err:#}").contains("bone-radius"), "{err:#}");
    let missing = load_dataset(&dir.path().join("nothing")).unwrap_err();
    assert!(missing.to_string().contains("inbetween dataset"));
}

/// `--radius on` trains only the radius models; `--test-character` reports on one body's test
/// windows; an unknown body is a clear error before any training.
#[test]
fn an_ablation_of_radius_models_on_one_character() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synthetic");
    eval::synthetic_dataset(8, 2).write(&data).unwrap();
    let plan = |character: &str| Plan {
        dataset: data.clone(),
        characters: PathBuf::from("fixtures/characters"),
        schedule: Schedule::Full(tiny_epochs(1)),
        seeds: 1,
        seeds_of: Vec::new(),
        designs: vec![TokenDesign::One],
        radius: Some(true),
        holdout_character: None,
        leave_out_source: None,
        test_source: None,
        test_character: Some(character.into()),
        test_windows: None,
        swap: (SWAP.0.into(), SWAP.1.into()),
        quick: false,
        reuse: false,
        out: Some(dir.path().join("results")),
        runs: Some(dir.path().join("runs")),
        options: tiny_arch(),
    };
    let err = experiments::ablation::run(&plan("nobody"), &Silent)
        .err()
        .expect("an unknown character is refused");
    assert!(err.to_string().contains("--test-character nobody"), "{err}");
    assert!(!dir.path().join("runs").exists(), "nothing trained");
    let report = experiments::ablation::run(&plan("heavy"), &Silent).unwrap();
    let names: Vec<&str> = report
        .summary
        .rows
        .iter()
        .map(|r| r.name.as_str())
        .collect();
    assert_eq!(names[0], "One-token + radius", "{names:?}");
    assert!(!names.contains(&"One-token"), "{names:?}");
    assert!(
        report
            .summary
            .protocol
            .contains("test windows of character heavy only"),
        "{}",
        report.summary.protocol
    );
    let dataset = motion_data::Dataset::read(&data).unwrap();
    let splits = experiments::make_splits(&dataset, Protocol::Full, None).unwrap();
    let heavy = splits
        .test
        .iter()
        .filter(|&&w| dataset.manifest.characters[dataset.character[w] as usize].name == "heavy")
        .count();
    assert!(heavy > 0 && heavy < splits.test.len());
    assert!(
        report
            .summary
            .protocol
            .contains(&format!("/ {heavy} test windows")),
        "{}",
        report.summary.protocol
    );
    assert!(
        report.section.contains("character-heavy"),
        "{}",
        report.section
    );
}

/// A folder trained with other options is neither reused nor resumed under the asked ones: its
/// recipe names what differs; a folder without a recipe (written before recipes) is checked on
/// what its checkpoint records; an unreadable recipe is an error naming the file.
#[test]
fn a_folder_trained_otherwise_is_neither_reused_nor_resumed() {
    let dataset = eval::synthetic_dataset(8, 3);
    let splits = make_splits(&dataset, Protocol::Scale, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let spec = |(options, scale): (TrainOptions, ScaleOptions), resume: bool| {
        common::one_token_scale(&dataset, &splits, 2, options, scale, out.clone(), resume)
    };
    let asked = (
        tiny_arch(),
        ScaleOptions {
            steps: 10,
            ..tiny_scale()
        },
    );
    train_run(&spec(asked.clone(), false), &Silent).unwrap();
    let recipe = std::fs::read_to_string(out.join(experiments::RECIPE_FILE)).unwrap();
    assert!(
        recipe.contains("\"dropout\": \"0.1\"") && recipe.contains("\"steps\": \"10\""),
        "{recipe}"
    );
    assert!(experiments::finished_run(&spec(asked.clone(), false)).is_some());
    // Another dropout, another budget: not reused, and refused on resume with what differs.
    for (other, expected) in [
        (
            (
                TrainOptions {
                    dropout: 0.0,
                    ..asked.0.clone()
                },
                asked.1.clone(),
            ),
            "dropout 0.1 (asked for 0)",
        ),
        (
            (
                asked.0.clone(),
                ScaleOptions {
                    steps: 20,
                    warmup: 2,
                    ..asked.1.clone()
                },
            ),
            "steps 10 (asked for 20), warmup 5 (asked for 2)",
        ),
    ] {
        assert!(experiments::finished_run(&spec(other.clone(), false)).is_none());
        let Err(err) = train_run(&spec(other, true), &Silent) else {
            panic!("a folder trained otherwise was resumed");
        };
        let err = format!("{err:#}");
        assert!(err.contains(expected) && err.contains("run"), "{err}");
    }
    // Written before recipes: the checkpoint still tells the dropout, not the budget.
    std::fs::remove_file(out.join(experiments::RECIPE_FILE)).unwrap();
    assert!(experiments::finished_run(&spec(asked.clone(), false)).is_some());
    let no_dropout = (
        TrainOptions {
            dropout: 0.0,
            ..asked.0.clone()
        },
        asked.1.clone(),
    );
    assert!(experiments::finished_run(&spec(no_dropout.clone(), false)).is_none());
    let Err(err) = train_run(&spec(no_dropout, true), &Silent) else {
        panic!("a folder without a recipe was resumed with another dropout");
    };
    assert!(
        format!("{err:#}").contains("dropout 0.1 (asked for 0)"),
        "{err:#}"
    );
    // A recipe that is not one.
    std::fs::write(out.join(experiments::RECIPE_FILE), "[1, 2").unwrap();
    let Err(err) = train_run(&spec(asked.clone(), true), &Silent) else {
        panic!("an unreadable recipe was accepted");
    };
    let err = format!("{err:#}");
    assert!(
        err.contains(experiments::RECIPE_FILE) && err.contains("not a run recipe"),
        "{err}"
    );
    // A fresh run into the folder, stopped before its first step: the finished `last/` of the
    // run before it is gone at once, so it cannot pass for the new one's.
    let fresh = (
        TrainOptions {
            dropout: 0.0,
            ..asked.0.clone()
        },
        ScaleOptions {
            stop_at: Some(0),
            ..asked.1.clone()
        },
    );
    train_run(&spec(fresh.clone(), false), &Silent).unwrap();
    let done = (
        fresh.0,
        ScaleOptions {
            stop_at: None,
            ..fresh.1
        },
    );
    assert!(experiments::finished_run(&spec(done, false)).is_none());
    assert!(experiments::finished_run(&spec(asked, false)).is_none());
}
