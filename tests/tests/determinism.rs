//! Same seed, same episode: poses exactly, pixels exactly (on the same machine).
use wam_core::sim::expert::{human_episode, robot_episode, Episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task};

fn same(a: &Episode, b: &Episode) {
    assert_eq!(a.steps.len(), b.steps.len());
    for (x, y) in a.steps.iter().zip(&b.steps) {
        assert_eq!(x.frame, y.frame, "poses differ");
        assert_eq!(x.state, y.state);
        assert_eq!(x.action, y.action);
        assert_eq!(x.image, y.image, "pixels differ");
    }
    assert_eq!(a.score, b.score);
}

#[test]
fn robot_and_human_episodes_are_reproducible_from_their_seed() {
    let o = RecordOptions { render: true, max_steps: 60, action_noise: 0.0 };
    let spec = SceneSpec::new(Task::DeliverDrink, Setting::New, Embodiment::Robot, 7);
    same(&robot_episode(spec, 1, o).unwrap(), &robot_episode(spec, 1, o).unwrap());
    let hspec = SceneSpec { embodiment: Embodiment::Human, ..spec };
    same(&human_episode(hspec, 1, 7, o).unwrap(), &human_episode(hspec, 1, 7, o).unwrap());
    // A different seed gives a different scene.
    let other = robot_episode(SceneSpec { seed: 8, ..spec }, 1, o).unwrap();
    assert_ne!(other.steps[0].frame, robot_episode(spec, 1, o).unwrap().steps[0].frame);
}
