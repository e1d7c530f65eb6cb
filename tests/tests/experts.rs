//! The scripted experts complete every task × variant × setting (rubric progress 1.0).
use wam_core::sim::expert::{human_episode, robot_episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task};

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
