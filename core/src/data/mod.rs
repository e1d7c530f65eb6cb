//! Episodes on disk: the LeRobot v3.0 dataset layout ([`lerobot`]), the paired
//! robot/human dataset that meta-training reads ([`paired`]), and the phase synchronisation of
//! paper §3.2 that aligns a human video with a robot episode.

pub mod lerobot;
pub mod paired;
pub mod replay;

use std::path::PathBuf;

/// Errors reading or writing datasets.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or folder is missing.
    #[error("{0}: missing ({1})")]
    Missing(PathBuf, String),
    /// A metadata file is not what the format says.
    #[error("{0}: {1}")]
    Invalid(PathBuf, String),
    /// An episode index out of range.
    #[error("episode {0} does not exist (the dataset has {1})")]
    NoEpisode(usize, usize),
    /// Writing refused (the folder exists and is not empty).
    #[error("{0}: already exists and is not empty; write to another folder or remove it")]
    Exists(PathBuf),
    /// File system.
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// Parquet or Arrow.
    #[error("{0}: parquet: {1}")]
    Parquet(PathBuf, String),
    /// Video decoding or encoding.
    #[error(transparent)]
    Video(#[from] crate::video::VideoError),
    /// The simulator.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
}

/// Phase synchronisation (paper §3.2): for robot step `t` of `t_r`, the phase is φ = t / t_r, and
/// the paired human frame is the one nearest φ · t_h.
pub fn phase_sync(t: usize, t_r: usize, t_h: usize) -> usize {
    if t_r == 0 || t_h == 0 {
        return 0;
    }
    let phi = t as f64 / t_r as f64;
    ((phi * t_h as f64).round() as usize).min(t_h - 1)
}

/// The human frame index for every robot step of an episode.
pub fn phase_sync_all(t_r: usize, t_h: usize) -> Vec<usize> {
    (0..t_r).map(|t| phase_sync(t, t_r, t_h)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phase_sync_matches_the_paper() {
        // Equal lengths: identity.
        assert_eq!(phase_sync_all(5, 5), vec![0, 1, 2, 3, 4]);
        // Human twice as long: every other human frame.
        assert_eq!(phase_sync_all(4, 8), vec![0, 2, 4, 6]);
        // Human shorter: frames repeat, nearest by rounding, never past the end.
        assert_eq!(phase_sync_all(6, 3), vec![0, 1, 1, 2, 2, 2]);
        assert_eq!(phase_sync(9, 10, 7), 6);
        assert_eq!(phase_sync(0, 0, 7), 0);
    }
}
