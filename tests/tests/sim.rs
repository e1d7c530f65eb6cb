//! The world itself: end-effector control through IK, attach-on-grasp, bad actions, the scene
//! description, and the task catalogue.
use wam_core::sim::describe::{describe, poses, GeomKind, SceneDescription};
use wam_core::sim::math::dist;
use wam_core::sim::world::ACTION_DIM;
use wam_core::sim::{Embodiment, Hand, SceneSpec, Setting, Task, World};

#[test]
fn differential_ik_tracks_end_effector_commands() {
    let mut w = World::new(SceneSpec::new(Task::SwapPlace, Setting::Orig, Embodiment::Robot, 0)).unwrap();
    let h = w.layout().table_h;
    let goals = [[-0.05, 0.1, h + 0.12], [0.15, 0.05, h + 0.05]];
    for _ in 0..40 {
        let mut a = [0.0; ACTION_DIM];
        for hand in [Hand::Left, Hand::Right] {
            let c = w.command(hand).pos;
            let g = goals[hand.idx()];
            for k in 0..3 {
                a[5 * hand.idx() + k] = (g[k] - c[k]).clamp(-0.02, 0.02);
            }
            a[5 * hand.idx() + 3] = 0.05; // turn the wrist too
        }
        w.step_robot(&a);
    }
    for _ in 0..5 {
        w.step_robot(&[0.0; ACTION_DIM]);
    }
    for hand in [Hand::Left, Hand::Right] {
        let (p, yaw) = w.ee(hand);
        assert!(dist(p, goals[hand.idx()]) < 0.01, "{hand:?} at {p:?}, commanded {:?}", goals[hand.idx()]);
        assert!((yaw - w.command(hand).yaw).abs() < 0.05, "{hand:?} yaw {yaw} vs {}", w.command(hand).yaw);
    }
}

#[test]
fn a_closed_gripper_carries_an_object_and_an_open_one_drops_it() {
    let mut w = World::new(SceneSpec::new(Task::SwapPlace, Setting::Orig, Embodiment::Robot, 0)).unwrap();
    let red = w.object_pose(0).pos;
    let go = |w: &mut World, target: [f64; 3], grip: f64, n: usize| {
        for _ in 0..n {
            let c = w.command(Hand::Left).pos;
            let mut a = [0.0; ACTION_DIM];
            for k in 0..3 {
                a[k] = (target[k] - c[k]).clamp(-0.02, 0.02);
            }
            a[4] = grip;
            w.step_robot(&a);
        }
    };
    go(&mut w, red, 0.0, 30);
    go(&mut w, red, 1.0, 3);
    let up = [red[0], red[1] + 0.08, red[2] + 0.1];
    go(&mut w, up, 1.0, 20);
    assert!(dist(w.object_pose(0).pos, up) < 0.02, "carried: {:?}", w.object_pose(0).pos);
    go(&mut w, up, 0.0, 10);
    let p = w.object_pose(0).pos;
    assert!((p[2] - red[2]).abs() < 0.01 && dist(p, up) > 0.05, "dropped to the table: {p:?}");
}

#[test]
fn non_finite_actions_are_ignored() {
    let mut w = World::new(SceneSpec::new(Task::TableBussing, Setting::New, Embodiment::Robot, 1)).unwrap();
    let before = w.ee(Hand::Right).0;
    let mut a = [f64::NAN; ACTION_DIM];
    a[6] = f64::INFINITY;
    w.step_robot(&a);
    assert!(dist(w.ee(Hand::Right).0, before) < 0.005);
    let mut h = World::new(SceneSpec::new(Task::TableBussing, Setting::New, Embodiment::Human, 1)).unwrap();
    h.step_human([[f64::NAN; 3], [0.0, 0.0, 1.0]], [f64::NAN, 0.0]);
    assert!(h.frame().ee.iter().flatten().all(|v| v.is_finite()));
}

#[test]
fn scene_description_covers_every_body_and_geom() {
    let w = World::new(SceneSpec::new(Task::StampPaper, Setting::New, Embodiment::Robot, 2)).unwrap();
    let d = describe(&w);
    assert_eq!(d.bodies.len(), w.model().ffi().nbody as usize);
    assert_eq!(d.geoms.len(), w.model().ffi().ngeom as usize);
    for name in ["obj_stamp", "fix_ink", "fix_left_mark", "l_hand", "r_finger_a"] {
        assert!(d.bodies.iter().any(|b| b.name == name), "{name} missing");
    }
    assert!(d.geoms.iter().any(|g| g.kind == GeomKind::Plane));
    assert!(d.geoms.iter().all(|g| g.body < d.bodies.len()));
    let back: SceneDescription = serde_json::from_str(&serde_json::to_string(&d).unwrap()).unwrap();
    assert_eq!(back, d);
    let p = poses(&w);
    assert_eq!(p.poses.len(), d.bodies.len());
    let h = World::new(SceneSpec::new(Task::StampPaper, Setting::New, Embodiment::Human, 2)).unwrap();
    let dh = describe(&h);
    assert!(dh.bodies.iter().any(|b| b.name == "l_thumb") && !dh.bodies.iter().any(|b| b.name == "l_turret"));
}

#[test]
fn every_task_has_two_to_four_variants_and_names_parse() {
    for t in Task::ALL {
        let n = t.variants().len();
        assert!((2..=4).contains(&n), "{t}");
        assert_eq!(t.name().parse::<Task>().unwrap(), t);
        for (i, v) in t.variants().iter().enumerate() {
            assert_eq!(t.variant(v).unwrap(), i);
        }
        assert!(t.variant("nonsense").unwrap_err().to_string().contains(t.variants()[0]));
    }
    assert!("pour-water".parse::<Task>().unwrap_err().to_string().contains("transfer-bottle"));
}
