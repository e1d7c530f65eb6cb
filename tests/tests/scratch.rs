use wam_core::sim::expert::{human_episode, robot_episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, rubric};
#[test]
fn scratch() {
    let o = RecordOptions { render: false, max_steps: 400 };
    for task in Task::ALL {
        let nv = task.variants().len();
        for setting in Setting::ALL {
            let (mut ok, mut n, mut hok, mut lens, mut hlens) = (0, 0, 0, 0, 0);
            let mut cross = vec![vec![0.0; nv]; nv];
            for seed in 100..120 {
                for v in 0..nv {
                    let ep = robot_episode(SceneSpec::new(task, setting, Embodiment::Robot, seed), v, o).unwrap();
                    n += 1; lens += ep.steps.len();
                    if ep.score.progress >= 1.0 { ok += 1 }
                    let frames: Vec<_> = ep.steps.iter().map(|s| s.frame.clone()).collect();
                    for w in 0..nv { cross[v][w] += rubric::score(&ep.layout, w, &frames).progress / 20.0; }
                    let h = human_episode(SceneSpec::new(task, setting, Embodiment::Human, seed), v, seed, o).unwrap();
                    hlens += h.steps.len();
                    if h.score.progress >= 1.0 { hok += 1 }
                }
            }
            println!("{task} {setting}: robot {ok}/{n} (mean len {}), human {hok}/{n} (mean len {}); cross {:?}", lens / n, hlens / n,
                cross.iter().map(|r| r.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>()).collect::<Vec<_>>());
        }
    }
}
