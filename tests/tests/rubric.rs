//! Each task's rubric on hand-built pose sequences: exact scores, partial credit, prerequisites,
//! and variant-specific milestones that the wrong variant does not earn.

use wam_core::sim::rubric::score;
use wam_core::sim::scene::Layout;
use wam_core::sim::{Setting, Task};
use wam_tests::{frame, initial, off, AWAY};

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-9, "progress {a}, expected {b}");
}

#[test]
fn transfer_bottle_scores_each_milestone_with_the_papers_weights() {
    let l = Layout::sample(Task::TransferBottle, Setting::Orig, 0);
    let p0 = initial(&l)[0];
    let g = l.objects[0].grasp[1][0];
    let up = off(p0, 0.0, 0.0, 0.1);
    let near_box = &l.fixtures[0];
    let in_box = [near_box.pos[0], near_box.pos[1], near_box.top() + l.objects[0].shape.rest_height()];
    let seq = vec![
        frame([AWAY, AWAY], [0.0, 0.0], &[p0]),
        frame([off(p0, -g, 0.0, 0.05), AWAY], [0.0, 0.0], &[p0]),                 // reach +0.05
        frame([off(p0, -g, 0.0, 0.0), AWAY], [1.0, 0.0], &[p0]),                  // closed but not lifted
        frame([off(up, -g, 0.0, 0.0), AWAY], [1.0, 0.0], &[up]),                  // grasp +0.10
        frame([off(up, -g, 0.0, 0.0), off(up, g, 0.0, 0.05)], [1.0, 0.0], &[up]), // receive +0.05
        frame([off(up, -g, 0.0, 0.0), off(up, g, 0.0, 0.0)], [1.0, 1.0], &[up]),  // right grasp +0.15
        frame([off(up, -g, 0.0, 0.0), off(up, g, 0.0, 0.0)], [0.0, 1.0], &[up]),  // left releases +0.10
    ];
    close(score(&l, 0, &seq).progress, 0.45);
    let over = off(in_box, 0.0, 0.0, 0.12);
    let mut full = seq.clone();
    full.push(frame([AWAY, off(over, g, 0.0, 0.0)], [0.0, 1.0], &[over])); // reach to place +0.05
    full.push(frame([AWAY, off(over, g, 0.0, 0.0)], [0.0, 0.0], &[in_box])); // placed +0.50
    let s = score(&l, 0, &full);
    close(s.progress, 1.0);
    assert_eq!(s.milestones.iter().map(|m| m.reached_at).collect::<Vec<_>>(), [1, 3, 4, 5, 6, 7, 8].map(Some));
    // The same motion scored against the far box: the placing milestones are not earned.
    close(score(&l, 1, &full).progress, 0.45);
    // The right hand grasping first earns nothing for it: the left grasp is a prerequisite.
    let wrong = vec![frame([AWAY, off(p0, g, 0.0, 0.0)], [0.0, 1.0], &[p0]), frame([AWAY, off(up, g, 0.0, 0.0)], [0.0, 1.0], &[up])];
    close(score(&l, 0, &wrong).progress, 0.0);
}

#[test]
fn table_bussing_scores_grasp_and_release_into_the_bin() {
    let l = Layout::sample(Task::TableBussing, Setting::New, 3);
    let mut objs = initial(&l);
    let cup0 = objs[0];
    let bin = &l.fixtures[0];
    let mut seq = vec![frame([cup0, AWAY], [1.0, 0.0], &objs)];
    objs[0] = off(cup0, 0.0, 0.0, 0.08);
    seq.push(frame([off(objs[0], 0.0, 0.0, 0.01), AWAY], [1.0, 0.0], &objs)); // grasp point is 1 cm up
    close(score(&l, 0, &seq).progress, 0.5);
    objs[0] = [bin.pos[0], bin.pos[1], bin.top() + l.objects[0].shape.rest_height()];
    seq.push(frame([off(objs[0], 0.0, 0.0, 0.1), AWAY], [0.0, 0.0], &objs));
    close(score(&l, 0, &seq).progress, 1.0);
    // Shown the bowl, clearing the cup earns nothing.
    close(score(&l, 1, &seq).progress, 0.0);
}

#[test]
fn deliver_drink_counts_only_the_shown_recipient() {
    let l = Layout::sample(Task::DeliverDrink, Setting::Orig, 1);
    let d0 = initial(&l)[0];
    let right = &l.fixtures[2];
    let lifted = off(d0, 0.0, 0.0, 0.1);
    let carried = [right.pos[0] - 0.05, right.pos[1], lifted[2]];
    let on = [right.pos[0], right.pos[1], right.top() + l.objects[0].shape.rest_height()];
    let seq = vec![frame([AWAY, lifted], [0.0, 1.0], &[lifted]), frame([AWAY, carried], [0.0, 1.0], &[carried]), frame([AWAY, off(on, 0.0, 0.0, 0.1)], [0.0, 0.0], &[on])];
    close(score(&l, 2, &seq).progress, 1.0);
    close(score(&l, 2, &seq[..2]).progress, 0.6);
    close(score(&l, 0, &seq).progress, 0.3); // shown "left": only the grasp counts
}

#[test]
fn swap_place_follows_the_order_of_the_shown_variant() {
    let l = Layout::sample(Task::SwapPlace, Setting::Orig, 2);
    let [red0, blue0]: [_; 2] = initial(&l).try_into().unwrap();
    let buf = &l.fixtures[0];
    let rest = l.objects[0].shape.rest_height();
    let on_buf = [buf.pos[0], buf.pos[1], buf.top() + rest];
    let at = |p: [f64; 3]| [p[0], p[1], l.table_h + rest];
    let up = |p: [f64; 3]| off(p, 0.0, 0.0, 0.1);
    let seq = vec![
        frame([up(red0), AWAY], [1.0, 0.0], &[up(red0), blue0]), // A (red) picked: 0.2
        frame([AWAY, AWAY], [0.0, 0.0], &[on_buf, blue0]),       // A staged: 0.3
        frame([AWAY, up(blue0)], [0.0, 1.0], &[on_buf, up(blue0)]),
        frame([AWAY, AWAY], [0.0, 0.0], &[on_buf, at(red0)]), // B at A's place: 0.3
        frame([AWAY, up(on_buf)], [0.0, 1.0], &[up(on_buf), at(red0)]),
        frame([AWAY, AWAY], [0.0, 0.0], &[at(blue0), at(red0)]), // A at B's place: 0.2
    ];
    close(score(&l, 0, &seq).progress, 1.0);
    close(score(&l, 0, &seq[..2]).progress, 0.5);
    close(score(&l, 0, &seq[..4]).progress, 0.8);
    // Shown blue-first, this sequence never picks blue first from its place then stages it.
    let s = score(&l, 1, &seq);
    assert!(s.progress <= 0.2 + 1e-9, "{s:?}");
}

#[test]
fn stamp_paper_needs_ink_before_the_shown_mark() {
    let l = Layout::sample(Task::StampPaper, Setting::New, 5);
    let s0 = initial(&l)[0];
    let g = l.objects[0].grasp[0][2];
    let rest = l.objects[0].shape.rest_height();
    let ink = &l.fixtures[0];
    let (left, right) = (&l.fixtures[2], &l.fixtures[3]);
    let held = |p: [f64; 3]| frame([AWAY, off(p, 0.0, 0.0, g)], [0.0, 1.0], &[p]);
    let on = |f: &wam_core::sim::scene::Fixture| [f.pos[0], f.pos[1], f.top() + rest];
    let seq_ink = vec![
        frame([AWAY, off(s0, 0.0, 0.0, g + 0.05)], [0.0, 0.0], &[s0]), // reach 0.05
        held(off(s0, 0.0, 0.0, 0.1)),                                  // grasped 0.15
        held(off(on(ink), 0.0, 0.0, 0.05)),                            // reach ink 0.05
        held(on(ink)),                                                 // inked 0.20
    ];
    close(score(&l, 0, &seq_ink).progress, 0.45);
    let mut to_left = seq_ink.clone();
    to_left.push(held(off(on(left), 0.0, 0.0, 0.05))); // reach paper 0.05
    to_left.push(held(on(left))); // stamped 0.50
    close(score(&l, 0, &to_left).progress, 1.0);
    close(score(&l, 1, &to_left).progress, 0.45); // the right mark was shown

    // Stamping without ink earns only the reach and the grasp.
    let dry = vec![seq_ink[0].clone(), seq_ink[1].clone(), held(off(on(right), 0.0, 0.0, 0.05)), held(on(right))];
    close(score(&l, 1, &dry).progress, 0.2);
}
