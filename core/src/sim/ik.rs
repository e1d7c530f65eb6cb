//! Differential inverse kinematics: damped least squares on MuJoCo's site Jacobian,
//! `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`, with `faer` solving the 6×6 system.

use super::math::{self, M3, V3};
use faer::linalg::solvers::Solve;
use faer::Mat;

/// Damping λ of the least-squares step: keeps steps bounded near singular poses.
pub const DAMPING: f64 = 0.05;
/// Largest joint change of one iteration (radians).
pub const MAX_STEP: f64 = 0.2;

/// The 6-vector error from the current end-effector pose to a target: position, then the
/// rotation error `½ Σᵢ rᵢ × r*ᵢ` over the frame axes.
pub fn pose_error(pos: V3, rot: &M3, target_pos: V3, target_rot: &M3) -> [f64; 6] {
    let dp = math::sub(target_pos, pos);
    let mut dr = [0.0; 3];
    for c in 0..3 {
        let e = math::cross(math::mat_col(rot, c), math::mat_col(target_rot, c));
        dr = math::add(dr, math::scale(e, 0.5));
    }
    [dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]]
}

/// One damped-least-squares step. `jacp` and `jacr` are MuJoCo's 3×nv row-major Jacobians;
/// `dofs` picks the arm's columns. Returns Δq for those dofs, each clamped to [`MAX_STEP`].
/// Rotation rows are weighted by `rot_weight` (metres per radian) to balance the units.
pub fn dls_step(jacp: &[f64], jacr: &[f64], nv: usize, dofs: &[usize], err: &[f64; 6], rot_weight: f64) -> Vec<f64> {
    let n = dofs.len();
    let j = Mat::<f64>::from_fn(6, n, |r, c| {
        let d = dofs[c];
        if r < 3 {
            jacp[r * nv + d]
        } else {
            rot_weight * jacr[(r - 3) * nv + d]
        }
    });
    let e = Mat::<f64>::from_fn(6, 1, |r, _| if r < 3 { err[r] } else { rot_weight * err[r] });
    let mut a = &j * j.transpose();
    for i in 0..6 {
        a[(i, i)] += DAMPING * DAMPING;
    }
    // J Jᵀ + λ² I is symmetric positive definite, so Cholesky always succeeds; fall back to LU
    // only to be safe against round-off.
    let y = match a.llt(faer::Side::Lower) {
        Ok(llt) => llt.solve(&e),
        Err(_) => a.partial_piv_lu().solve(&e),
    };
    let dq = j.transpose() * y;
    (0..n).map(|i| dq[(i, 0)].clamp(-MAX_STEP, MAX_STEP)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dls_step_solves_a_well_conditioned_system() {
        // A 6-dof "arm" whose Jacobian is the identity: one step moves by e/(1+λ²).
        let nv = 6;
        let mut jacp = vec![0.0; 3 * nv];
        let mut jacr = vec![0.0; 3 * nv];
        for i in 0..3 {
            jacp[i * nv + i] = 1.0;
            jacr[i * nv + 3 + i] = 1.0;
        }
        let err = [0.01, -0.02, 0.03, 0.01, 0.0, -0.01];
        let dq = dls_step(&jacp, &jacr, nv, &[0, 1, 2, 3, 4, 5], &err, 1.0);
        for i in 0..6 {
            let want = err[i] / (1.0 + DAMPING * DAMPING);
            assert!((dq[i] - want).abs() < 1e-12, "{i}: {} vs {want}", dq[i]);
        }
    }

    #[test]
    fn pose_error_of_a_yaw_is_about_z() {
        let e = pose_error([0.0; 3], &math::rot_z(0.0), [0.0; 3], &math::rot_z(0.1));
        assert!(e[0].abs() + e[1].abs() + e[2].abs() + e[3].abs() + e[4].abs() < 1e-12);
        assert!((e[5] - 0.1_f64.sin()).abs() < 1e-12);
    }
}
