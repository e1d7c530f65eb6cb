//! Video I/O through OpenCV (Debian's build, FFmpeg backend): decode any mp4/avi/webm/mkv or a
//! folder of images into RGB frames with resizing and frame-rate subsampling; encode mp4; read
//! and write PNG. Missing, empty, truncated and non-video inputs give a [`VideoError`] that
//! says which file and what to do — never a panic and never an empty video.

use crate::sim::world::Image;
use opencv::core::{Mat, Size, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};
use std::path::{Path, PathBuf};

/// Errors of video decoding and encoding.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// The path does not exist.
    #[error("{0}: no such file or folder")]
    Missing(PathBuf),
    /// The file has no bytes.
    #[error("{0}: the file is empty")]
    Empty(PathBuf),
    /// OpenCV could not open the file as a video.
    #[error("{0}: not a readable video (unknown format, or the file is truncated or corrupt)")]
    NotVideo(PathBuf),
    /// The file opened but no frame could be decoded.
    #[error("{0}: no frame could be decoded (the file is truncated or corrupt)")]
    NoFrames(PathBuf),
    /// A folder held no images.
    #[error("{0}: the folder holds no .png/.jpg/.jpeg/.bmp images")]
    NoImages(PathBuf),
    /// An image in a folder could not be read.
    #[error("{0}: not a readable image")]
    BadImage(PathBuf),
    /// A writer could not be opened or written.
    #[error("{0}: could not write: {1}")]
    Write(PathBuf, String),
    /// Bad arguments (zero size, no frames to encode, mismatched frame sizes).
    #[error("{0}")]
    Invalid(String),
    /// Decoding was stopped by its caller.
    #[error("{0}: decoding cancelled")]
    Cancelled(PathBuf),
    /// No camera at that index.
    #[error("no camera at index {0} (is one plugged in, and may this user open /dev/video{0}?); load a video file instead")]
    NoCamera(i32),
    /// An OpenCV call failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Decoded frames and their frame rate.
#[derive(Debug, Clone)]
pub struct Video {
    /// RGB frames, all the same size.
    pub frames: Vec<Image>,
    /// Frames per second after subsampling.
    pub fps: f64,
    /// Frames per second of the source.
    pub source_fps: f64,
}

/// How to decode.
#[derive(Debug, Clone, Copy, Default)]
pub struct DecodeOptions {
    /// Resize every frame to `(width, height)`.
    pub size: Option<(u32, u32)>,
    /// Subsample to at most this frame rate (never upsample).
    pub fps: Option<f64>,
    /// Stop after this many output frames.
    pub max_frames: Option<usize>,
    /// Frame rate assumed for an image folder.
    pub folder_fps: Option<f64>,
    /// Source frames to skip before decoding starts (an episode inside a longer file).
    pub skip: usize,
}

const IMAGE_EXTS: [&str; 4] = ["png", "jpg", "jpeg", "bmp"];

/// Decodes a video file or a folder of images.
pub fn decode(path: &Path, opts: &DecodeOptions) -> Result<Video, VideoError> {
    decode_with_progress(path, opts, &mut |_, _| true)
}

/// [`decode`], calling `progress(read, total)` as source frames are read (`total`: the
/// container's frame count, 0 where it does not say; about 100 calls); decoding stops with
/// [`VideoError::Cancelled`] when it returns false. Only the frames kept are converted and
/// resized: the others are demuxed and decoded, never copied out.
pub fn decode_with_progress(path: &Path, opts: &DecodeOptions, progress: &mut dyn FnMut(usize, usize) -> bool) -> Result<Video, VideoError> {
    if !path.exists() {
        return Err(VideoError::Missing(path.into()));
    }
    if path.is_dir() {
        return decode_folder(path, opts);
    }
    if std::fs::metadata(path).map(|m| m.len()).unwrap_or(0) == 0 {
        return Err(VideoError::Empty(path.into()));
    }
    let name = path.to_string_lossy();
    let mut cap = videoio::VideoCapture::from_file(&*name, videoio::CAP_FFMPEG)?;
    if !cap.is_opened()? {
        return Err(VideoError::NotVideo(path.into()));
    }
    let mut source_fps = cap.get(videoio::CAP_PROP_FPS)?;
    if !source_fps.is_finite() || source_fps <= 0.0 {
        source_fps = 30.0;
    }
    let (keep, fps) = subsampler(source_fps, opts.fps);
    let total = cap.get(videoio::CAP_PROP_FRAME_COUNT).ok().filter(|n| n.is_finite() && *n > 0.0).map_or(0, |n| n as usize);
    let every = (total / 100).max(10);
    let mut frames = Vec::new();
    let mut mat = Mat::default();
    let mut i = 0usize;
    // grab() decodes a frame; only the kept ones are retrieved (colour-converted and copied at
    // full size before the resize): on a 720p video kept at a third of its frames that is ~10 %
    // of the decode.
    while cap.grab()? {
        let kept = i >= opts.skip && keep(i - opts.skip);
        i += 1;
        if i.is_multiple_of(every) && !progress(i, total) {
            return Err(VideoError::Cancelled(path.into()));
        }
        if !kept {
            continue;
        }
        if !cap.retrieve(&mut mat, 0)? || mat.empty() {
            break;
        }
        frames.push(to_image(&mat, opts.size)?);
        if opts.max_frames.is_some_and(|m| frames.len() >= m) {
            break;
        }
    }
    if !progress(i, total.max(i)) {
        return Err(VideoError::Cancelled(path.into()));
    }
    if frames.is_empty() {
        return Err(VideoError::NoFrames(path.into()));
    }
    Ok(Video { frames, fps, source_fps })
}

/// Records from camera `index` (OpenCV): up to `max_frames` frames at about `fps`, resized to
/// `size`; `on_frame` sees each frame as it arrives, `cancel` ends the recording early (what
/// was recorded is kept). A missing camera is [`VideoError::NoCamera`].
pub fn record(index: i32, fps: f64, max_frames: usize, size: Option<(u32, u32)>, on_frame: &mut dyn FnMut(usize, &Image), cancel: &std::sync::atomic::AtomicBool) -> Result<Video, VideoError> {
    let mut cap = videoio::VideoCapture::new(index, videoio::CAP_ANY).map_err(|_| VideoError::NoCamera(index))?;
    if !cap.is_opened().unwrap_or(false) {
        return Err(VideoError::NoCamera(index));
    }
    let mut source_fps = cap.get(videoio::CAP_PROP_FPS).unwrap_or(30.0);
    if !source_fps.is_finite() || source_fps <= 0.0 {
        source_fps = 30.0;
    }
    let (keep, out_fps) = subsampler(source_fps, Some(fps));
    let mut frames = Vec::new();
    let mut mat = Mat::default();
    let mut i = 0usize;
    while frames.len() < max_frames && !cancel.load(std::sync::atomic::Ordering::Relaxed) {
        if !cap.read(&mut mat)? || mat.empty() {
            break;
        }
        if keep(i) {
            let img = to_image(&mat, size)?;
            on_frame(frames.len(), &img);
            frames.push(img);
        }
        i += 1;
    }
    if frames.is_empty() {
        return Err(VideoError::NoCamera(index));
    }
    Ok(Video { frames, fps: out_fps, source_fps })
}

/// Returns which source frames to keep for the target rate, and the resulting rate.
fn subsampler(source: f64, target: Option<f64>) -> (impl Fn(usize) -> bool, f64) {
    let ratio = match target {
        Some(t) if t > 0.0 && t < source => source / t,
        _ => 1.0,
    };
    // Keep frame i when it is the first at or after the next output instant.
    let keep = move |i: usize| ((i as f64) / ratio).floor() != (((i as f64) - 1.0) / ratio).floor() || i == 0;
    (keep, source / ratio)
}

fn decode_folder(dir: &Path, opts: &DecodeOptions) -> Result<Video, VideoError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|_| VideoError::Missing(dir.into()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().and_then(|e| e.to_str()).is_some_and(|e| IMAGE_EXTS.contains(&e.to_ascii_lowercase().as_str())))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(VideoError::NoImages(dir.into()));
    }
    let source_fps = opts.folder_fps.unwrap_or(10.0);
    let (keep, fps) = subsampler(source_fps, opts.fps);
    let mut frames = Vec::new();
    for (i, f) in files.iter().skip(opts.skip).enumerate() {
        if !keep(i) {
            continue;
        }
        let mat = imgcodecs::imread(&*f.to_string_lossy(), imgcodecs::IMREAD_COLOR)?;
        if mat.empty() {
            return Err(VideoError::BadImage(f.clone()));
        }
        frames.push(to_image(&mat, opts.size)?);
        if opts.max_frames.is_some_and(|m| frames.len() >= m) {
            break;
        }
    }
    Ok(Video { frames, fps, source_fps })
}

/// A BGR OpenCV matrix to an RGB image, resized if asked.
fn to_image(bgr: &Mat, size: Option<(u32, u32)>) -> Result<Image, VideoError> {
    let mut m = bgr.clone();
    if let Some((w, h)) = size {
        if w == 0 || h == 0 {
            return Err(VideoError::Invalid("the resize target must be at least 1×1".into()));
        }
        let mut r = Mat::default();
        imgproc::resize(&m, &mut r, Size::new(w as i32, h as i32), 0.0, 0.0, imgproc::INTER_AREA)?;
        m = r;
    }
    let mut rgb = Mat::default();
    imgproc::cvt_color(&m, &mut rgb, imgproc::COLOR_BGR2RGB, 0)?;
    let rgb = if rgb.is_continuous() { rgb } else { rgb.try_clone()? };
    Ok(Image { width: rgb.cols() as u32, height: rgb.rows() as u32, rgb: rgb.data_bytes()?.to_vec() })
}

/// An RGB image to a BGR OpenCV matrix.
fn to_bgr(img: &Image) -> Result<Mat, VideoError> {
    if img.rgb.len() != (img.width * img.height * 3) as usize {
        return Err(VideoError::Invalid(format!("an image of {}×{} needs {} bytes, got {}", img.width, img.height, img.width * img.height * 3, img.rgb.len())));
    }
    let flat = Mat::from_slice(&img.rgb)?;
    let rgb = flat.reshape(3, img.height as i32)?;
    let mut bgr = Mat::default();
    imgproc::cvt_color(&rgb, &mut bgr, imgproc::COLOR_RGB2BGR, 0)?;
    Ok(bgr)
}

/// Codecs to try for a container, best first.
fn codecs_for(path: &Path) -> Result<&'static [[char; 4]], VideoError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).unwrap_or_default();
    Ok(match ext.as_str() {
        "mp4" | "m4v" | "mov" => &[['a', 'v', 'c', '1'], ['m', 'p', '4', 'v']],
        "avi" => &[['M', 'J', 'P', 'G'], ['F', 'F', 'V', '1']],
        "webm" => &[['V', 'P', '8', '0'], ['V', 'P', '9', '0']],
        "mkv" => &[['F', 'F', 'V', '1'], ['M', 'J', 'P', 'G']],
        _ => return Err(VideoError::Invalid(format!("{}: write .mp4, .avi, .webm or .mkv", path.display()))),
    })
}

/// A streaming video encoder. The container follows the extension: .mp4 (H.264 where the FFmpeg
/// build has it, else MPEG-4 part 2), .avi (MJPEG), .webm (VP8), .mkv (FFV1, lossless).
pub struct VideoWriter {
    path: PathBuf,
    writer: videoio::VideoWriter,
    size: (u32, u32),
    frames: usize,
}

impl VideoWriter {
    /// Opens `path` for frames of `width × height` at `fps`. The parent folder must exist.
    pub fn create(path: &Path, width: u32, height: u32, fps: f64) -> Result<VideoWriter, VideoError> {
        if width == 0 || height == 0 || fps <= 0.0 || !fps.is_finite() {
            return Err(VideoError::Invalid(format!("cannot encode {width}×{height} frames at {fps} fps")));
        }
        let size = Size::new(width as i32, height as i32);
        let name = path.to_string_lossy();
        for cc in codecs_for(path)? {
            let fourcc = videoio::VideoWriter::fourcc(cc[0], cc[1], cc[2], cc[3])?;
            let w = videoio::VideoWriter::new_with_backend(&*name, videoio::CAP_FFMPEG, fourcc, fps, size, true)?;
            if w.is_opened()? {
                return Ok(VideoWriter { path: path.into(), writer: w, size: (width, height), frames: 0 });
            }
        }
        Err(VideoError::Write(path.into(), "no encoder could be opened (does the folder exist?)".into()))
    }

    /// Appends a frame.
    pub fn write(&mut self, img: &Image) -> Result<(), VideoError> {
        if (img.width, img.height) != self.size {
            return Err(VideoError::Invalid(format!("{}: frame of {}×{} in a {}×{} video", self.path.display(), img.width, img.height, self.size.0, self.size.1)));
        }
        self.writer.write(&to_bgr(img)?)?;
        self.frames += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Flushes and closes the file.
    pub fn finish(mut self) -> Result<(), VideoError> {
        self.writer.release()?;
        Ok(())
    }
}

/// Encodes frames to a video file (see [`VideoWriter`] for the containers).
pub fn encode(path: &Path, frames: &[Image], fps: f64) -> Result<(), VideoError> {
    let first = frames.first().ok_or_else(|| VideoError::Invalid("no frames to encode".into()))?;
    let mut w = VideoWriter::create(path, first.width, first.height, fps)?;
    for f in frames {
        w.write(f)?;
    }
    w.finish()
}

/// Writes a PNG.
pub fn write_png(path: &Path, img: &Image) -> Result<(), VideoError> {
    let ok = imgcodecs::imwrite(&*path.to_string_lossy(), &to_bgr(img)?, &Vector::new())?;
    if !ok {
        return Err(VideoError::Write(path.into(), "OpenCV could not write the PNG".into()));
    }
    Ok(())
}

/// Reads an image file (PNG, JPEG, …) as RGB.
pub fn read_image(path: &Path) -> Result<Image, VideoError> {
    if !path.exists() {
        return Err(VideoError::Missing(path.into()));
    }
    let mat = imgcodecs::imread(&*path.to_string_lossy(), imgcodecs::IMREAD_COLOR)?;
    if mat.empty() {
        return Err(VideoError::BadImage(path.into()));
    }
    to_image(&mat, None)
}

/// Tiles images into a grid (row-major, `cols` per row), e.g. for montages.
pub fn montage(images: &[Image], cols: usize) -> Result<Image, VideoError> {
    let first = images.first().ok_or_else(|| VideoError::Invalid("no images for a montage".into()))?;
    let (w, h) = (first.width as usize, first.height as usize);
    if images.iter().any(|i| i.width as usize != w || i.height as usize != h) {
        return Err(VideoError::Invalid("montage images must have the same size".into()));
    }
    let cols = cols.max(1);
    let rows = images.len().div_ceil(cols);
    let (tw, th) = (cols * w, rows * h);
    let mut out = vec![255u8; tw * th * 3];
    for (k, img) in images.iter().enumerate() {
        let (r, c) = (k / cols, k % cols);
        for y in 0..h {
            let src = &img.rgb[y * w * 3..(y + 1) * w * 3];
            let dst = ((r * h + y) * tw + c * w) * 3;
            out[dst..dst + w * 3].copy_from_slice(src);
        }
    }
    Ok(Image { width: tw as u32, height: th as u32, rgb: out })
}
