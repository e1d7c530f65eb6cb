//! The scripted experts complete every task × variant × setting (rubric progress 1.0).
use wam_core::sim::expert::{human_episode, robot_episode, RecordOptions};
use wam_core::sim::{rubric, Embodiment, SceneSpec, Setting, Task};

fn opts() -> RecordOptions {
    RecordOptions { render: false, max_steps: 400 }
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
                        failures.push(format!("{task} {} {setting} seed {seed}: {:.2} after {} steps, missing {:?}", task.variants()[v], ep.score.progress, ep.steps.len(),
                            ep.score.milestones.iter().filter(|m| m.reached_at.is_none()).map(|m| m.name.clone()).collect::<Vec<_>>()));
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
                        failures.push(format!("{task} {} {setting} seed {seed}: {:.2} after {} steps, missing {:?}", task.variants()[v], ep.score.progress, ep.steps.len(),
                            ep.score.milestones.iter().filter(|m| m.reached_at.is_none()).map(|m| m.name.clone()).collect::<Vec<_>>()));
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
