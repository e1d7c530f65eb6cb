//! Rendering: `orig` and `new` differ measurably; the human and robot renders of one scene differ
//! where the embodiment is and agree on the objects.
use wam_core::sim::describe::{describe, project};
use wam_core::sim::scene::ARM_BASES;
use wam_core::sim::world::Image;
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, World};

fn mean_abs_diff(a: &Image, b: &Image) -> f64 {
    a.rgb.iter().zip(&b.rgb).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.rgb.len() as f64
}

fn pixel(img: &Image, x: i64, y: i64) -> [f64; 3] {
    let x = x.clamp(0, img.width as i64 - 1) as usize;
    let y = y.clamp(0, img.height as i64 - 1) as usize;
    let k = (y * img.width as usize + x) * 3;
    [img.rgb[k] as f64, img.rgb[k + 1] as f64, img.rgb[k + 2] as f64]
}

fn window(img: &Image, (u, v): (f64, f64), r: i64) -> Vec<[f64; 3]> {
    let (u, v) = (u.round() as i64, v.round() as i64);
    (-r..=r).flat_map(|dy| (-r..=r).map(move |dx| (dx, dy))).map(|(dx, dy)| pixel(img, u + dx, v + dy)).collect()
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

/// How differently two renders look around the projections of one world point: the median,
/// over the pixels of a 7×7 window in `a`, of the distance to the nearest colour in the window
/// of `b`. Small when both show the same things near the point, even a pixel or two apart.
fn disagreement(a: &Image, pa: (f64, f64), b: &Image, pb: (f64, f64)) -> f64 {
    let (wa, wb) = (window(a, pa, 3), window(b, pb, 3));
    let mut d: Vec<f64> = wa.iter().map(|x| wb.iter().map(|y| dist(*x, *y)).fold(f64::INFINITY, f64::min)).collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[test]
fn orig_and_new_renders_differ_measurably() {
    for task in Task::ALL {
        let a = World::new(SceneSpec::new(task, Setting::Orig, Embodiment::Robot, 3)).unwrap().render().unwrap();
        let b = World::new(SceneSpec::new(task, Setting::New, Embodiment::Robot, 3)).unwrap().render().unwrap();
        assert_eq!(a.rgb.len(), 64 * 64 * 3);
        let d = mean_abs_diff(&a, &b);
        assert!(d > 10.0, "{task}: orig and new differ by only {d:.1} per channel");
        // Two orig scenes of different seeds look alike: only object positions jitter.
        let c = World::new(SceneSpec::new(task, Setting::Orig, Embodiment::Robot, 4)).unwrap().render().unwrap();
        assert!(mean_abs_diff(&a, &c) < d / 2.0, "{task}");
    }
}

#[test]
fn human_and_robot_renders_differ_on_the_embodiment_and_agree_on_objects() {
    let res = 128;
    for task in Task::ALL {
        let spec = SceneSpec { task, setting: Setting::Orig, embodiment: Embodiment::Robot, seed: 5, resolution: res };
        let mut rw = World::new(spec).unwrap();
        let mut hw = World::new(SceneSpec { embodiment: Embodiment::Human, ..spec }).unwrap();
        let (ri, hi) = (rw.render().unwrap(), hw.render().unwrap());
        let (rc, hc) = (describe(&rw).camera, describe(&hw).camera);
        assert_ne!(rc, hc, "the human camera sits a little differently");
        // Objects: both cameras see the same colours around each object.
        for (i, o) in rw.layout().objects.iter().enumerate() {
            let p = rw.object_pose(i).pos;
            let (pr, ph) = (project(&rc, p, res, res).unwrap(), project(&hc, p, res, res).unwrap());
            let d = disagreement(&ri, pr, &hi, ph);
            assert!(d < 25.0, "{task} {}: renders disagree by {d:.1} around the object", o.name);
        }
        // The measure can fail: the household version of the scene disagrees around its objects.
        let mut nw = World::new(SceneSpec { setting: Setting::New, ..spec }).unwrap();
        let ni = nw.render().unwrap();
        let nc = describe(&nw).camera;
        let worst = (0..nw.layout().objects.len())
            .map(|i| {
                let p = nw.object_pose(i).pos;
                disagreement(&ni, project(&nc, p, res, res).unwrap(), &ri, project(&rc, p, res, res).unwrap())
            })
            .fold(0.0, f64::max);
        assert!(worst > 25.0, "{task}: orig and new agree around every object ({worst:.1})");
        // The embodiment: the robot's arm bases are dark in the robot render; in the human render
        // the same spot shows the table.
        let h = rw.layout().table_h;
        let mut differs = 0;
        for b in ARM_BASES {
            let p = [b[0], b[1], h + 0.06];
            if disagreement(&ri, project(&rc, p, res, res).unwrap(), &hi, project(&hc, p, res, res).unwrap()) > 60.0 {
                differs += 1;
            }
        }
        assert_eq!(differs, 2, "{task}: the arm bases should show only in the robot render");
        assert!(mean_abs_diff(&ri, &hi) > 3.0);
    }
}
