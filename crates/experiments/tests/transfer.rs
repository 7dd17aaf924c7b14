//! Reading windows at another playback speed (`--speed`) and drawing batches evenly over the
//! sources (`--sampling sources`): what a window read at a rate holds, and that both options
//! reach the run's recipe, resume exactly and are refused where they cannot work (that only
//! the scale protocol takes them is its type's: `inbetween`'s argument tests).

mod common;

use experiments::{
    make_splits, train_run, BaseChoice, Protocol, RunSpec, Sampling, ScaleOptions, Silent,
    SpeedRange, TrainOptions,
};
use motion_data::{Dataset, Layout, WINDOW};

/// The synthetic dataset in the sequences layout: its windows of a take and body are
/// consecutive frames, so each window's first frame in the arrays is its index times 40.
/// Takes alternate between two sources.
fn sequences(n_takes: usize, windows_per_take: usize) -> Dataset {
    let mut dataset = eval::synthetic_dataset(n_takes, windows_per_take);
    dataset.manifest.layout = Layout::Sequences;
    dataset.frame = (0..dataset.n_windows())
        .map(|w| (w * WINDOW) as u32)
        .collect();
    for (t, take) in dataset.manifest.takes.iter_mut().enumerate() {
        take.source = if t % 2 == 0 { "even" } else { "odd" }.into();
    }
    dataset
}

#[test]
fn a_window_read_at_a_rate_holds_the_takes_frames_at_that_rate() {
    let dataset = sequences(2, 3);
    let width = dataset.n_joints() * 3;
    // Window 0 is the first of its take (frames 0..40 of 120); windows 1 and 2 follow it.
    let take_frame = |f: usize| &dataset.euler[f * width..(f + 1) * width];
    let take_root = |f: usize| &dataset.root[f * 3..(f + 1) * 3];
    let (euler, root, rate) = dataset.window_at_rate(0, 1.0).unwrap();
    assert_eq!(rate, 1.0);
    assert_eq!(euler, dataset.window_euler(0));
    assert_eq!(root, dataset.window_root(0));
    // Twice as fast: frame i is the take's frame 2i, past the window's own 40 frames.
    let (euler, root, rate) = dataset.window_at_rate(0, 2.0).unwrap();
    assert_eq!(rate, 2.0);
    for i in 0..WINDOW {
        assert_eq!(&euler[i * width..(i + 1) * width], take_frame(2 * i), "{i}");
        assert_eq!(&root[i * 3..(i + 1) * 3], take_root(2 * i), "{i}");
    }
    // Half as fast: odd frames lie halfway between two of the take's.
    let (euler, _, _) = dataset.window_at_rate(0, 0.5).unwrap();
    for i in 0..WINDOW {
        for c in 0..width {
            let expected = if i % 2 == 0 {
                take_frame(i / 2)[c]
            } else {
                0.5 * (take_frame(i / 2)[c] + take_frame(i / 2 + 1)[c])
            };
            assert!((euler[i * width + c] - expected).abs() < 1e-6, "{i} {c}");
        }
    }
    // The last window of a take has no frame after it: it cannot be read faster, and never
    // reaches into the next take's frames.
    let (euler, _, rate) = dataset.window_at_rate(2, 3.0).unwrap();
    assert_eq!(rate, 1.0);
    assert_eq!(euler, dataset.window_euler(2));
    // The middle one can be read at most at 79/39 (frames 40..119).
    let (euler, _, rate) = dataset.window_at_rate(1, 3.0).unwrap();
    assert!((rate - 79.0 / 39.0).abs() < 1e-6, "{rate}");
    assert_eq!(&euler[(WINDOW - 1) * width..], take_frame(119));
    // No rate that is not a positive number; nothing outside the windows in that layout.
    assert!(dataset.window_at_rate(0, f32::NAN).is_none());
    assert!(dataset.window_at_rate(0, 0.0).is_none());
    assert!(dataset.window_at_rate(0, -1.0).is_none());
    let windows = eval::synthetic_dataset(2, 3);
    assert!(windows.window_at_rate(0, 2.0).is_none());
    // Materialised as the commands read a dataset, the windows keep their sequences beside them.
    let materialised = dataset.clone().materialise_keeping_sequences();
    assert!(materialised.manifest.layout == Layout::Windows);
    assert_eq!(materialised.window_euler(1), dataset.window_euler(1));
    for (w, rate) in [(0, 2.0), (1, 0.7), (1, 3.0), (5, 1.6)] {
        assert_eq!(
            materialised.window_at_rate(w, rate),
            dataset.window_at_rate(w, rate),
            "{w} {rate}"
        );
    }
}

/// Angles stored unwrapped along a take come back re-wrapped, as every window is read.
#[test]
fn a_window_read_at_a_rate_is_rewrapped_as_stored_windows_are() {
    let original = sequences(1, 3);
    let mut turned = original.clone();
    // Unwrapping along a take that spins may leave a window whole turns away from (-pi, pi].
    for v in &mut turned.euler {
        *v += 2.0 * std::f32::consts::TAU;
    }
    for (w, rate) in [(0, 2.0), (1, 0.5), (1, 1.3)] {
        let (want, _, _) = original.window_at_rate(w, rate).unwrap();
        let (got, _, _) = turned.window_at_rate(w, rate).unwrap();
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-5, "{w} {rate}: {a} against {b}");
        }
    }
}

#[test]
fn speed_ranges_parse_and_refuse_what_no_window_can_be_read_at() {
    let range = SpeedRange::parse("0.7:1.6").unwrap();
    assert_eq!((range.slowest, range.fastest), (0.7, 1.6));
    assert_eq!(range.name(), "0.7:1.6");
    assert!((range.at(0.0) - 0.7).abs() < 1e-6);
    // Log-uniform: the middle of the draw is the geometric mean.
    assert!((range.at(0.5) - (0.7f32 * 1.6).sqrt()).abs() < 1e-5);
    assert!(SpeedRange::parse("1:1").unwrap().is_recorded());
    assert_eq!(SpeedRange::parse("1.5").unwrap().at(0.3), 1.5);
    for bad in ["", "fast", "0:1", "2:1", "-1:2", "1:nan", "1:100"] {
        assert!(SpeedRange::parse(bad).is_err(), "{bad}");
    }
}

fn options(speed: SpeedRange, sampling: Sampling) -> (TrainOptions, ScaleOptions) {
    let options = TrainOptions {
        d_model: 16,
        layers: 1,
        heads: 2,
        d_ff: 32,
        batch_size: 8,
        base: BaseChoice::Cubic,
        mirror: false,
        dropout: 0.0,
        ..TrainOptions::default()
    };
    let scale = ScaleOptions {
        steps: 20,
        warmup: 5,
        eval_every: 10,
        speed,
        sampling,
        ..ScaleOptions::default()
    };
    (options, scale)
}

#[test]
fn speed_and_sampling_reach_the_recipe_resume_exactly_and_are_refused_where_they_cannot_work() {
    let dataset = sequences(8, 3);
    let splits = make_splits(&dataset, Protocol::Scale, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let fast = SpeedRange::parse("0.5:2").unwrap();
    let spec = |out: &str, (options, scale): (TrainOptions, ScaleOptions), resume: bool| {
        common::one_token_scale(
            &dataset,
            &splits,
            2,
            options,
            scale,
            dir.path().join(out),
            resume,
        )
    };
    let both = options(fast, Sampling::Sources);
    let whole = train_run(&spec("whole", both.clone(), false), &Silent).unwrap();
    let recipe =
        std::fs::read_to_string(dir.path().join("whole").join(experiments::RECIPE_FILE)).unwrap();
    assert!(recipe.contains("\"speed\": \"0.5:2\""), "{recipe}");
    assert!(recipe.contains("\"sampling\": \"sources\""), "{recipe}");
    // Interrupted and resumed, the run ends where the uninterrupted one did: the speeds and
    // sources are drawn from the step's own generator.
    let stopped = (
        both.0.clone(),
        ScaleOptions {
            stop_at: Some(13),
            ..both.1.clone()
        },
    );
    train_run(&spec("split", stopped, false), &Silent).unwrap();
    let resumed = train_run(&spec("split", both.clone(), true), &Silent).unwrap();
    let last = |r: &experiments::RunResult| r.history.last().unwrap().val_loss;
    assert_eq!(last(&whole), last(&resumed));
    assert!(last(&whole).is_finite());
    // The draws change the training: the same run as recorded ends elsewhere.
    let recorded = train_run(
        &spec(
            "recorded",
            options(SpeedRange::RECORDED, Sampling::Sources),
            false,
        ),
        &Silent,
    )
    .unwrap();
    assert_ne!(last(&whole), last(&recorded));
    // Neither reused nor resumed under other options; a folder whose recipe predates the
    // options trained as their defaults do.
    let plain = options(SpeedRange::RECORDED, Sampling::Windows);
    assert!(experiments::finished_run(&spec("whole", both.clone(), false)).is_some());
    assert!(experiments::finished_run(&spec("whole", plain.clone(), false)).is_none());
    let Err(err) = train_run(&spec("whole", plain.clone(), true), &Silent) else {
        panic!("a run read at other speeds resumed as recorded");
    };
    let message = format!("{err:#}");
    assert!(
        message.contains("speed 0.5:2") && message.contains("sampling sources"),
        "{message}"
    );
    train_run(&spec("older", plain.clone(), false), &Silent).unwrap();
    let recipe_path = dir.path().join("older").join(experiments::RECIPE_FILE);
    let recipe = std::fs::read_to_string(&recipe_path).unwrap();
    let older: String = recipe
        .lines()
        .filter(|l| !l.contains("\"speed\"") && !l.contains("\"sampling\""))
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(older, recipe);
    std::fs::write(&recipe_path, older).unwrap();
    assert!(experiments::finished_run(&spec("older", plain, false)).is_some());
    assert!(experiments::finished_run(&spec("older", both, false)).is_none());
    // A dataset of windows keeps no frame outside them.
    let windows = eval::synthetic_dataset(8, 3);
    let windows_splits = make_splits(&windows, Protocol::Scale, None).unwrap();
    let Err(err) = train_run(
        &RunSpec {
            dataset: &windows,
            splits: &windows_splits,
            ..spec("windows", options(fast, Sampling::Windows), false)
        },
        &Silent,
    ) else {
        panic!("speeds read from a windows-layout dataset");
    };
    assert!(format!("{err:#}").contains("sequences"), "{err:#}");
}

/// `--std-floor` reaches the checkpoint's statistics (so predict uses it), and a run trained
/// with one floor is neither reused nor resumed with another.
#[test]
fn the_std_floor_reaches_the_checkpoint_and_is_checked_on_reuse_and_resume() {
    let dataset = eval::synthetic_dataset(8, 3);
    let splits = make_splits(&dataset, Protocol::Scale, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let spec = |floor: f32, resume: bool| {
        let (options, scale) = options(SpeedRange::RECORDED, Sampling::Windows);
        let options = TrainOptions {
            std_floor_deg: floor,
            ..options
        };
        let scale = ScaleOptions { steps: 10, ..scale };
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
    let floor_deg = 20.0f32;
    let result = train_run(&spec(floor_deg, false), &Silent).unwrap();
    let angles = 3 * dataset.n_joints();
    let stds = &result.best.config.normalisation.frame_std;
    assert!(stds[..angles].iter().all(|&s| s >= floor_deg.to_radians()));
    // The synthetic motion has channels that move less than 20 degrees: the floor changed them.
    assert!(stds[..angles].iter().any(|&s| s == floor_deg.to_radians()));
    assert!(experiments::finished_run(&spec(floor_deg, false)).is_some());
    assert!(experiments::finished_run(&spec(0.0, false)).is_none());
    let Err(err) = train_run(&spec(0.0, true), &Silent) else {
        panic!("a run with a floor resumed without it");
    };
    assert!(format!("{err:#}").contains("std-floor 20"), "{err:#}");
}

/// Read for a run at other speeds, a sequences-layout dataset keeps its sequences beside its
/// windows; read otherwise, it keeps only the windows.
#[test]
fn the_sequences_are_kept_only_for_a_run_at_other_speeds() {
    let dataset = sequences(2, 3);
    let dir = tempfile::tempdir().unwrap();
    dataset.write(dir.path()).unwrap();
    let plain = experiments::load_dataset(dir.path()).unwrap();
    assert!(plain.sequences.is_none() && plain.window_at_rate(0, 2.0).is_none());
    let fast = SpeedRange::parse("0.5:2").unwrap();
    let kept = experiments::load_dataset_for_speed(dir.path(), fast).unwrap();
    assert_eq!(kept.window_euler(1), plain.window_euler(1));
    assert_eq!(kept.window_at_rate(0, 2.0), dataset.window_at_rate(0, 2.0));
    let recorded = experiments::load_dataset_for_speed(dir.path(), SpeedRange::RECORDED).unwrap();
    assert!(recorded.sequences.is_none());
}
