//! Video decode/encode through OpenCV: every container round-trips, resizing and fps
//! subsampling work, and bad inputs give clear errors.
use std::path::Path;
use wam_core::sim::world::Image;
use wam_core::video::{self, DecodeOptions, VideoError};

fn frames(n: usize, w: u32, h: u32) -> Vec<Image> {
    // A moving bright square on a gradient: easy to check after lossy codecs.
    (0..n)
        .map(|i| {
            let mut rgb = vec![0u8; (w * h * 3) as usize];
            for y in 0..h {
                for x in 0..w {
                    let k = ((y * w + x) * 3) as usize;
                    let inside = x >= (i as u32 * 2) % w && x < (i as u32 * 2) % w + 8 && (8..16).contains(&y);
                    rgb[k] = if inside { 250 } else { (x * 4) as u8 };
                    rgb[k + 1] = if inside { 250 } else { (y * 4) as u8 };
                    rgb[k + 2] = 60;
                }
            }
            Image { width: w, height: h, rgb }
        })
        .collect()
}

fn mean_abs_diff(a: &Image, b: &Image) -> f64 {
    a.rgb.iter().zip(&b.rgb).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.rgb.len() as f64
}

#[test]
fn every_container_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let src = frames(20, 64, 48);
    for ext in ["mp4", "avi", "webm", "mkv"] {
        let p = dir.path().join(format!("clip.{ext}"));
        video::encode(&p, &src, 10.0).unwrap();
        let v = video::decode(&p, &DecodeOptions::default()).unwrap();
        assert_eq!(v.frames.len(), 20, "{ext}");
        assert_eq!((v.frames[0].width, v.frames[0].height), (64, 48), "{ext}");
        assert!((v.source_fps - 10.0).abs() < 0.5, "{ext}: fps {}", v.source_fps);
        for (a, b) in src.iter().zip(&v.frames) {
            assert!(mean_abs_diff(a, b) < 8.0, "{ext}: frames differ by {}", mean_abs_diff(a, b));
        }
    }
}

#[test]
fn resize_subsample_skip_and_image_folders() {
    let dir = tempfile::tempdir().unwrap();
    let src = frames(30, 64, 64);
    let p = dir.path().join("clip.mp4");
    video::encode(&p, &src, 30.0).unwrap();
    let v = video::decode(&p, &DecodeOptions { size: Some((32, 16)), fps: Some(10.0), ..Default::default() }).unwrap();
    assert_eq!(v.frames.len(), 10);
    assert!((v.fps - 10.0).abs() < 1e-6);
    assert_eq!((v.frames[0].width, v.frames[0].height), (32, 16));
    let v = video::decode(&p, &DecodeOptions { skip: 25, ..Default::default() }).unwrap();
    assert_eq!(v.frames.len(), 5);
    assert!(mean_abs_diff(&v.frames[0], &src[25]) < 8.0);

    let folder = dir.path().join("frames");
    std::fs::create_dir(&folder).unwrap();
    for (i, f) in src.iter().take(6).enumerate() {
        video::write_png(&folder.join(format!("{i:04}.png")), f).unwrap();
    }
    std::fs::write(folder.join("notes.txt"), "ignored").unwrap();
    let v = video::decode(&folder, &DecodeOptions::default()).unwrap();
    assert_eq!(v.frames.len(), 6);
    assert_eq!(v.frames[3], src[3], "PNG is lossless");
}

fn err(p: &Path) -> VideoError {
    video::decode(p, &DecodeOptions::default()).expect_err("decoding should fail")
}

#[test]
fn bad_inputs_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.mp4");
    assert!(matches!(err(&missing), VideoError::Missing(_)));
    assert!(err(&missing).to_string().contains("no such file"));

    let empty = dir.path().join("empty.mp4");
    std::fs::write(&empty, b"").unwrap();
    assert!(matches!(err(&empty), VideoError::Empty(_)));

    let text = dir.path().join("notes.mp4");
    std::fs::write(&text, "this is not a video at all, just words\n".repeat(50)).unwrap();
    let e = err(&text);
    assert!(matches!(e, VideoError::NotVideo(_) | VideoError::NoFrames(_)), "{e}");
    assert!(e.to_string().contains("notes.mp4"));

    // The first kilobyte of a real mp4: the header is there, the frames are not.
    let good = dir.path().join("good.mp4");
    video::encode(&good, &frames(30, 64, 64), 10.0).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path().join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len().min(1024)]).unwrap();
    let e = err(&cut);
    assert!(matches!(e, VideoError::NotVideo(_) | VideoError::NoFrames(_)), "{e}");

    let empty_dir = dir.path().join("nothing");
    std::fs::create_dir(&empty_dir).unwrap();
    assert!(matches!(err(&empty_dir), VideoError::NoImages(_)));

    let bad_png = dir.path().join("pngs");
    std::fs::create_dir(&bad_png).unwrap();
    std::fs::write(bad_png.join("0001.png"), b"not a png").unwrap();
    assert!(matches!(err(&bad_png), VideoError::BadImage(_)));

    assert!(matches!(video::encode(&dir.path().join("x.gif"), &frames(2, 8, 8), 10.0), Err(VideoError::Invalid(_))));
    assert!(matches!(video::encode(&dir.path().join("x.mp4"), &[], 10.0), Err(VideoError::Invalid(_))));
}

#[test]
fn subsampling_keeps_the_right_frames_and_reports_progress() {
    // Frame i is one flat grey of level 8·i: which source frame was kept is readable after the codec.
    let dir = tempfile::tempdir().unwrap();
    let src: Vec<Image> = (0..30u32).map(|i| Image { width: 32, height: 32, rgb: vec![(8 * i) as u8; 32 * 32 * 3] }).collect();
    let p = dir.path().join("grey.avi");
    video::encode(&p, &src, 30.0).unwrap();
    let mut calls = Vec::new();
    let v = video::decode_with_progress(&p, &DecodeOptions { size: Some((8, 8)), fps: Some(10.0), ..Default::default() }, &mut |read, total| {
        calls.push((read, total));
        true
    })
    .unwrap();
    assert_eq!(v.frames.len(), 10);
    for (k, f) in v.frames.iter().enumerate() {
        let mean = f.rgb.iter().map(|&x| x as f64).sum::<f64>() / f.rgb.len() as f64;
        assert!((mean - 24.0 * k as f64).abs() < 6.0, "output frame {k} should be source frame {}: grey {mean}", 3 * k);
    }
    // Progress reaches every source frame, and the container's count is passed on.
    assert_eq!(calls.last(), Some(&(30, 30)), "{calls:?}");
    assert!(calls.windows(2).all(|w| w[0].0 <= w[1].0));
    // A caller that says stop stops the decode, with an error that says so.
    let e = video::decode_with_progress(&p, &DecodeOptions::default(), &mut |_, _| false).unwrap_err();
    assert!(matches!(e, VideoError::Cancelled(_)) && e.to_string().contains("grey.avi: decoding cancelled"), "{e}");
}
