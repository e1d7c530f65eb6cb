//! `--rerun FILE.rrd` / `--rerun-connect ADDR`: log a workstation session to Rerun, in
//! LeRobot's entity conventions (`observation.images.ego`, `action/i`, `state/i`, timelines
//! `frame_index` and `timestamp`), plus the 3D scene (`world/…`), the TTT losses (`ttt/…`,
//! timeline `ttt_step`), the imagined preview and the rubric's milestones, with a blueprint
//! that lays them out. Built with the `rerun` cargo feature only.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Where to log the session for Rerun.
#[derive(Args, Debug, Clone, Default)]
pub struct RerunArgs {
    /// Log the session to this .rrd file (open it with `rerun FILE.rrd`).
    #[arg(long)]
    pub rerun: Option<PathBuf>,
    /// Stream the session to a running Rerun viewer (e.g. rerun+http://127.0.0.1:9876/proxy).
    #[arg(long)]
    pub rerun_connect: Option<String>,
}

/// A running logger; [`Logger::finish`] flushes it.
pub struct Logger {
    #[cfg(feature = "rerun")]
    inner: imp::Inner,
}

impl RerunArgs {
    /// Starts logging `ws`'s events, if asked.
    pub fn start(&self, ws: &wam_core::workstation::Workstation) -> Result<Option<Logger>> {
        if self.rerun.is_none() && self.rerun_connect.is_none() {
            return Ok(None);
        }
        #[cfg(feature = "rerun")]
        {
            Ok(Some(Logger { inner: imp::Inner::start(self, ws)? }))
        }
        #[cfg(not(feature = "rerun"))]
        {
            let _ = ws;
            anyhow::bail!("this wam was built without Rerun support: rebuild with `cargo build --release -p wam --features rerun` (scripts/test.sh does)")
        }
    }
}

impl Logger {
    /// Logs what is still queued and closes the recording.
    pub fn finish(self) -> Result<()> {
        #[cfg(feature = "rerun")]
        {
            self.inner.finish()
        }
        #[cfg(not(feature = "rerun"))]
        {
            Ok(())
        }
    }
}

#[cfg(feature = "rerun")]
mod imp {
    use super::RerunArgs;
    use anyhow::{Context, Result};
    use rerun::blueprint::{Blueprint, BlueprintActivation, Horizontal, Spatial2DView, Spatial3DView, TextLogView, TimeSeriesView, Vertical};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::mpsc::{Receiver, RecvTimeoutError};
    use std::sync::Arc;
    use std::time::Duration;
    use wam_core::sim::describe::{GeomKind, SceneDescription};
    use wam_core::sim::world::Image;
    use wam_core::sim::CONTROL_HZ;
    use wam_core::workstation::{Event, Workstation};

    pub struct Inner {
        stop: Arc<AtomicBool>,
        thread: std::thread::JoinHandle<Result<()>>,
    }

    fn image(img: &Image) -> rerun::Image {
        rerun::Image::from_rgb24(img.rgb.clone(), [img.width, img.height])
    }

    fn quat(q: [f64; 4]) -> rerun::Quaternion {
        rerun::Quaternion::from_xyzw([q[1] as f32, q[2] as f32, q[3] as f32, q[0] as f32])
    }

    fn blueprint() -> Blueprint {
        Blueprint::new(Horizontal::new([
            Spatial3DView::new("world").with_origin("world").into(),
            Vertical::new([Spatial2DView::new("robot camera").with_origin("observation.images.ego").into(), Spatial2DView::new("imagined").with_origin("preview").into()]).into(),
            Vertical::new([
                TimeSeriesView::new("action").with_origin("action").into(),
                TimeSeriesView::new("state").with_origin("state").into(),
                TimeSeriesView::new("TTT losses").with_origin("ttt").into(),
                TextLogView::new("rubric").with_origin("rubric").into(),
            ])
            .into(),
        ]))
    }

    /// The scene's geometry, static, under `world/body_i/geom_g`.
    fn log_scene(rec: &rerun::RecordingStream, d: &SceneDescription) -> Result<()> {
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        for (g, geom) in d.geoms.iter().enumerate() {
            if geom.rgba[3] <= 0.0 {
                continue;
            }
            let path = format!("world/body_{}/geom_{g}", geom.body);
            let c = geom.rgba.map(|v| (v.clamp(0.0, 1.0) * 255.0) as u8);
            let color = rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3]);
            let s = geom.size.map(|v| v as f32);
            let local = rerun::Transform3D::from_translation_rotation(geom.pos.map(|v| v as f32), quat(geom.quat));
            match geom.kind {
                GeomKind::Box => rec.log_static(path.as_str(), &rerun::Boxes3D::from_half_sizes([s]).with_colors([color]).with_fill_mode(rerun::FillMode::Solid))?,
                GeomKind::Sphere => rec.log_static(path.as_str(), &rerun::Ellipsoids3D::from_half_sizes([[s[0]; 3]]).with_colors([color]).with_fill_mode(rerun::FillMode::Solid))?,
                GeomKind::Ellipsoid => rec.log_static(path.as_str(), &rerun::Ellipsoids3D::from_half_sizes([s]).with_colors([color]).with_fill_mode(rerun::FillMode::Solid))?,
                // Cylinders are shown as capsules: close enough for a viewer.
                GeomKind::Capsule | GeomKind::Cylinder => {
                    rec.log_static(path.as_str(), &rerun::Capsules3D::from_lengths_and_radii([2.0 * s[1]], [s[0]]).with_translations([[0.0, 0.0, -s[1]]]).with_colors([color]))?
                }
                GeomKind::Plane => rec.log_static(path.as_str(), &rerun::Boxes3D::from_half_sizes([[s[0].max(1.0), s[1].max(1.0), 0.001]]).with_colors([color]))?,
                GeomKind::Other => continue,
            }
            rec.log_static(path.as_str(), &local)?;
        }
        Ok(())
    }

    fn run(rec: rerun::RecordingStream, events: Receiver<Event>, stop: Arc<AtomicBool>) -> Result<()> {
        blueprint().send(&rec, BlueprintActivation::default())?;
        let mut ttt_step = 0i64;
        let mut preview_frame = 0i64;
        loop {
            let e = match events.recv_timeout(Duration::from_millis(50)) {
                Ok(e) => e,
                Err(RecvTimeoutError::Timeout) if stop.load(Ordering::Relaxed) => break,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            match e {
                Event::Scene { description, task, variant, setting, seed, .. } => {
                    log_scene(&rec, &description)?;
                    let variant = variant.map(|v| task.variants()[v]).unwrap_or("any variant");
                    rec.log("rubric", &rerun::TextLog::new(format!("scene: {task} / {variant} / {setting} / seed {seed}")))?;
                }
                Event::SimState { poses, progress, state, action } => {
                    rec.set_time_sequence("frame_index", poses.step as i64);
                    rec.set_duration_secs("timestamp", poses.step as f64 / CONTROL_HZ as f64);
                    for (i, p) in poses.poses.iter().enumerate() {
                        rec.log(format!("world/body_{i}"), &rerun::Transform3D::from_translation_rotation(p.pos.map(|v| v as f32), quat(p.quat)))?;
                    }
                    for (i, v) in state.iter().enumerate() {
                        rec.log(format!("state/{i}"), &rerun::Scalars::single(*v as f64))?;
                    }
                    for (i, v) in action.iter().enumerate() {
                        rec.log(format!("action/{i}"), &rerun::Scalars::single(*v))?;
                    }
                    rec.log("rubric/progress", &rerun::Scalars::single(progress))?;
                }
                Event::CameraFrame { step, frame } => {
                    rec.set_time_sequence("frame_index", step as i64);
                    rec.log("observation.images.ego", &image(&frame))?;
                }
                Event::Milestone { step, name, progress } => {
                    rec.set_time_sequence("frame_index", step as i64);
                    rec.log("rubric", &rerun::TextLog::new(format!("step {step}: {name} (progress {progress:.2})")))?;
                }
                Event::RolloutScore { score, steps, .. } => {
                    rec.log("rubric", &rerun::TextLog::new(format!("score {:.2} after {steps} steps", score.progress)))?;
                }
                Event::AdaptProgress { loss_vg, loss_kvm, total, .. } => {
                    rec.set_time_sequence("ttt_step", ttt_step);
                    ttt_step += 1;
                    rec.log("ttt/loss_vg", &rerun::Scalars::single(loss_vg))?;
                    rec.log("ttt/loss_kvm", &rerun::Scalars::single(loss_kvm))?;
                    rec.log("ttt/total", &rerun::Scalars::single(total))?;
                }
                Event::PreviewFrame { frame, .. } => {
                    rec.set_time_sequence("preview_frame", preview_frame);
                    preview_frame += 1;
                    rec.log("preview", &image(&frame))?;
                }
                _ => {}
            }
        }
        rec.flush_blocking().context("flushing the Rerun recording")?;
        Ok(())
    }

    impl Inner {
        pub fn start(a: &RerunArgs, ws: &Workstation) -> Result<Inner> {
            let b = rerun::RecordingStreamBuilder::new("wam-ttt");
            let rec = match (&a.rerun, &a.rerun_connect) {
                (Some(p), _) => b.save(p).with_context(|| format!("creating {}", p.display()))?,
                (None, Some(addr)) => b.connect_grpc_opts(addr.clone()).with_context(|| format!("connecting to the Rerun viewer at {addr}"))?,
                (None, None) => anyhow::bail!("no Rerun target"),
            };
            let events = ws.subscribe();
            let stop = Arc::new(AtomicBool::new(false));
            let s = stop.clone();
            let thread = std::thread::spawn(move || run(rec, events, s));
            Ok(Inner { stop, thread })
        }

        pub fn finish(self) -> Result<()> {
            self.stop.store(true, Ordering::Relaxed);
            self.thread.join().map_err(|_| anyhow::anyhow!("the Rerun logger panicked"))?
        }
    }
}
