//! The scripted experts complete every task × variant × setting (rubric progress 1.0).
use wam_core::sim::expert::{human_episode, robot_episode, RecordOptions};
use wam_core::sim::{rubric, Embodiment, SceneSpec, Setting, Task};

fn opts() -> RecordOptions {
    RecordOptions { render: false, max_steps: 400, action_noise: 0.0 }
}

#[test]
fn robot_expert_completes_every_task_variant_and_setting() {
    let mut failures = Vec::new();
    for task in Task::ALL {
        for v in 0..task.variants().len() {
            for setting in Setting::ALL {
                for seed in 0..3 {
                    let ep = robot_episode(SceneSpec::new(task, setting, Embodiment::Robot, seed), v, opts()).unwrap();
                    if ep.score.progress < 1.0 {
                        failures.push(format!(
                            "{task} {} {setting} seed {seed}: {:.2} after {} steps, missing {:?}",
                            task.variants()[v],
                            ep.score.progress,
                            ep.steps.len(),
                            ep.score.milestones.iter().filter(|m| m.reached_at.is_none()).map(|m| m.name.clone()).collect::<Vec<_>>()
                        ));
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "robot expert failures:\n{}", failures.join("\n"));
}

#[test]
fn human_expert_completes_every_task_variant_and_setting() {
    let mut failures = Vec::new();
    for task in Task::ALL {
        for v in 0..task.variants().len() {
            for setting in Setting::ALL {
                for seed in 0..3 {
                    let ep = human_episode(SceneSpec::new(task, setting, Embodiment::Human, seed), v, seed, opts()).unwrap();
                    if ep.score.progress < 1.0 {
                        failures.push(format!(
                            "{task} {} {setting} seed {seed}: {:.2} after {} steps, missing {:?}",
                            task.variants()[v],
                            ep.score.progress,
                            ep.steps.len(),
                            ep.score.milestones.iter().filter(|m| m.reached_at.is_none()).map(|m| m.name.clone()).collect::<Vec<_>>()
                        ));
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "human expert failures:\n{}", failures.join("\n"));
}

#[test]
fn performing_one_variant_does_not_score_full_progress_on_another() {
    // The rubric is what steering is judged by: only the shown variant earns 1.0.
    for task in Task::ALL {
        let n = task.variants().len();
        for v in 0..n {
            let ep = robot_episode(SceneSpec::new(task, Setting::New, Embodiment::Robot, 11), v, opts()).unwrap();
            let frames: Vec<_> = ep.steps.iter().map(|s| s.frame.clone()).collect();
            for w in 0..n {
                let p = rubric::score(&ep.layout, w, &frames).progress;
                if w == v {
                    assert!(p >= 1.0, "{task} {v}: {p}");
                } else {
                    assert!(p <= 0.5 + 1e-9, "{task}: performing {} scores {p} against {}", task.variants()[v], task.variants()[w]);
                }
            }
        }
    }
}

#[test]
fn a_perturbed_robot_expert_recovers_and_records_its_own_corrective_actions() {
    let spec = SceneSpec::new(Task::DeliverDrink, Setting::Orig, Embodiment::Robot, 3);
    let clean = robot_episode(spec, 1, opts()).unwrap();
    let noisy = robot_episode(spec, 1, RecordOptions { action_noise: 0.3, ..opts() }).unwrap();
    assert_eq!(noisy.score.progress, 1.0, "the expert corrects small perturbations and still completes the task");
    // The executed motion was perturbed: the states leave the clean trajectory.
    let drift = clean.steps.iter().zip(&noisy.steps).map(|(a, b)| (a.state[0] - b.state[0]).abs()).fold(0.0f32, f32::max);
    assert!(drift > 1e-3, "states never left the clean trajectory (max drift {drift})");
    // The recorded actions are the expert's own, within its speed limit (noise added to a
    // recorded action would exceed 0.8 × 3 cm now and then).
    let max = noisy.steps.iter().flat_map(|s| s.action.unwrap()[..3].to_vec()).fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(max <= 0.8 * 0.03 + 1e-6, "recorded |Δx| {max} exceeds the expert's speed");
    // Reproducible from the scene seed.
    let again = robot_episode(spec, 1, RecordOptions { action_noise: 0.3, ..opts() }).unwrap();
    assert_eq!(again.steps.len(), noisy.steps.len());
    assert_eq!(again.steps.last().unwrap().state, noisy.steps.last().unwrap().state);
}

/// The first step at which the expert's actions for two variants of one scene differ by more
/// than 2 mm (or 2 mrad), if they do.
fn divergence(a: &wam_core::sim::expert::Episode, b: &wam_core::sim::expert::Episode) -> Option<usize> {
    let n = a.steps.len().min(b.steps.len());
    (0..n).find(|&t| a.steps[t].action.unwrap().iter().zip(b.steps[t].action.unwrap().iter()).any(|(x, y)| (x - y).abs() > 0.002))
}

#[test]
fn the_variant_decides_the_first_actions_of_three_tasks_and_later_ones_of_two() {
    // What steering has to change, and when: in table-bussing (which object), deliver-drink
    // (which hand / where) and swap-place (which object first) the variants part at the first
    // action; in transfer-bottle and stamp-paper they share the first half of the episode.
    for task in Task::ALL {
        for seed in [100, 101] {
            let spec = SceneSpec::new(task, Setting::Orig, Embodiment::Robot, seed);
            let eps: Vec<_> = (0..task.variants().len()).map(|v| robot_episode(spec, v, opts()).unwrap()).collect();
            let first: Vec<Option<usize>> = eps[1..].iter().map(|e| divergence(&eps[0], e)).collect();
            println!("{task} seed {seed}: {} steps, variants part from variant 0 at {first:?}", eps[0].steps.len());
            let early = matches!(task, Task::TableBussing | Task::DeliverDrink | Task::SwapPlace);
            for f in first {
                let f = f.expect("every pair of variants differs somewhere");
                assert!(if early { f == 0 } else { f >= 40 }, "{task} seed {seed}: variants part at step {f}");
            }
        }
    }
}

/// Runs `expert` in charge of a fresh robot scene for up to 400 steps, with `perturb` changing
/// the executed action at each step (the label stays the expert's); its rubric progress.
fn drive(spec: SceneSpec, variant: usize, labeller: bool, perturb: &mut dyn FnMut(usize, &wam_core::sim::World, &mut [f64; 10])) -> f64 {
    use wam_core::sim::expert::{RobotExpert, SETTLE_STEPS};
    let mut world = wam_core::sim::World::new(spec).unwrap();
    let mut e = if labeller { RobotExpert::labeller(&world, variant) } else { RobotExpert::new(&world, variant) };
    let mut tracker = rubric::Tracker::new(world.layout(), variant);
    let mut settle = 0;
    for t in 0..400 {
        tracker.update(&world.frame());
        if e.done() {
            settle += 1;
            if settle > SETTLE_STEPS {
                break;
            }
        }
        let mut a = e.act(&world);
        perturb(t, &world, &mut a);
        world.step_robot(&a);
    }
    tracker.update(&world.frame());
    tracker.score().progress
}

#[test]
fn the_expert_as_a_labeller_completes_every_task_variant_and_setting_on_its_own() {
    // In charge, the labeller meets the world where its plan expects it, so it does what the
    // expert does.
    let mut failures = Vec::new();
    for task in Task::ALL {
        for v in 0..task.variants().len() {
            for setting in Setting::ALL {
                let p = drive(SceneSpec::new(task, setting, Embodiment::Robot, 1), v, true, &mut |_, _, _| {});
                if p < 1.0 {
                    failures.push(format!("{task} {} {setting}: {p:.2}", task.variants()[v]));
                }
            }
        }
    }
    assert!(failures.is_empty(), "labeller failures:\n{}", failures.join("\n"));
}

/// Opens the hand holding an object for 3 steps, 5 steps after the first grasp, once.
fn drop_once() -> impl FnMut(usize, &wam_core::sim::World, &mut [f64; 10]) {
    use wam_core::sim::Hand;
    let mut since: Option<usize> = None;
    move |t, w, a| {
        let holding = [Hand::Left, Hand::Right].into_iter().find(|&h| w.held_object(h).is_some());
        if since.is_none() && holding.is_some() {
            since = Some(t);
        }
        if let (Some(s), Some(h)) = (since, holding) {
            if (s + 5..s + 8).contains(&t) {
                a[5 * h.idx() + 4] = 0.0;
            }
        }
    }
}

#[test]
fn the_labeller_picks_up_again_what_was_dropped_where_the_recording_expert_does_not() {
    // An object dropped just after its grasp: the labeller goes back for it and completes the
    // task; the recording expert carries on with an empty hand. Both see the same drop.
    for task in [Task::DeliverDrink, Task::TableBussing, Task::SwapPlace] {
        let spec = SceneSpec::new(task, Setting::Orig, Embodiment::Robot, 2);
        assert_eq!(drive(spec, 0, true, &mut drop_once()), 1.0, "{task}: the labeller did not recover the dropped object");
        assert!(drive(spec, 0, false, &mut drop_once()) < 1.0, "{task}: the drop did not matter, so it tests nothing");
    }
}

#[test]
fn the_labeller_keeps_up_with_an_arm_that_is_ahead_of_its_plan() {
    // The recording expert does the task; a labeller started 10 steps after its grasp (the
    // drink lifted, on its way to the pad) must take up the plan where the arm is, not aim
    // back at the lift waypoint the arm has left: its labels point the way the arm goes.
    use wam_core::sim::expert::RobotExpert;
    use wam_core::sim::Hand;
    let spec = SceneSpec::new(Task::DeliverDrink, Setting::Orig, Embodiment::Robot, 4);
    let mut world = wam_core::sim::World::new(spec).unwrap();
    let mut lead = RobotExpert::new(&world, 2);
    let mut shadow: Option<RobotExpert> = None;
    let mut grasped_at = None;
    let (mut opposed, mut moving) = (0, 0);
    for t in 0..400 {
        if lead.done() {
            break;
        }
        let a = lead.act(&world);
        if grasped_at.is_none() && [Hand::Left, Hand::Right].iter().any(|&h| world.held_object(h).is_some()) {
            grasped_at = Some(t);
        }
        if grasped_at.is_some_and(|g| t >= g + 10) {
            let l = shadow.get_or_insert_with(|| RobotExpert::labeller(&world, 2)).act(&world);
            for o in [0, 5] {
                let (av, lv) = (&a[o..o + 3], &l[o..o + 3]);
                let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
                if norm(av) > 0.01 && norm(lv) > 0.01 {
                    moving += 1;
                    if av.iter().zip(lv).map(|(x, y)| x * y).sum::<f64>() < 0.0 {
                        opposed += 1;
                    }
                }
            }
        }
        world.step_robot(&a);
    }
    assert!(moving > 10, "the arm hardly moved while shadowed ({moving} moving steps)");
    assert!(opposed * 20 <= moving, "the labels pointed against the arm's motion in {opposed} of {moving} moving steps");
}
