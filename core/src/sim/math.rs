//! Small 3-D helpers on `[f64; 3]` vectors and MuJoCo's row-major 3×3 rotations and (w, x, y, z)
//! quaternions. Kept tiny on purpose: the heavy linear algebra (IK) goes through `faer`.

/// A point or direction in world coordinates (metres).
pub type V3 = [f64; 3];

/// `a + b`.
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
/// `a - b`.
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// `s · a`.
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
/// Euclidean norm.
pub fn norm(a: V3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
/// Distance between two points.
pub fn dist(a: V3, b: V3) -> f64 {
    norm(sub(a, b))
}
/// Distance in the table plane (x, y only).
pub fn dist_xy(a: V3, b: V3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}
/// Cross product.
pub fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
/// Unit vector along `a` (zero stays zero).
pub fn normalize(a: V3) -> V3 {
    let n = norm(a);
    if n < 1e-12 {
        a
    } else {
        scale(a, 1.0 / n)
    }
}
/// Linear interpolation `a + t (b − a)`.
pub fn lerp(a: V3, b: V3, t: f64) -> V3 {
    add(a, scale(sub(b, a), t))
}

/// Row-major 3×3 matrix (MuJoCo's `xmat` layout).
pub type M3 = [f64; 9];

/// Column `c` of a row-major rotation: the body's local axis `c` in world coordinates.
pub fn mat_col(m: &M3, c: usize) -> V3 {
    [m[c], m[3 + c], m[6 + c]]
}
/// `m · v`.
pub fn mat_vec(m: &M3, v: V3) -> V3 {
    [m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2], m[6] * v[0] + m[7] * v[1] + m[8] * v[2]]
}
/// `mᵀ · v`.
pub fn mat_t_vec(m: &M3, v: V3) -> V3 {
    [m[0] * v[0] + m[3] * v[1] + m[6] * v[2], m[1] * v[0] + m[4] * v[1] + m[7] * v[2], m[2] * v[0] + m[5] * v[1] + m[8] * v[2]]
}
/// `a · b` for row-major rotations.
pub fn mat_mul(a: &M3, b: &M3) -> M3 {
    let mut r = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            r[3 * i + j] = (0..3).map(|k| a[3 * i + k] * b[3 * k + j]).sum();
        }
    }
    r
}
/// `aᵀ`.
pub fn mat_t(a: &M3) -> M3 {
    [a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]]
}
/// Rotation about the world z axis by `yaw` radians.
pub fn rot_z(yaw: f64) -> M3 {
    let (s, c) = yaw.sin_cos();
    [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]
}
/// Yaw of a frame: the heading of its local x axis in the world xy plane.
pub fn yaw_of(m: &M3) -> f64 {
    m[3].atan2(m[0])
}
/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}
/// Rotation matrix of a unit quaternion (w, x, y, z).
pub fn quat_to_mat(q: [f64; 4]) -> M3 {
    let [w, x, y, z] = q;
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    ]
}
/// Unit quaternion (w, x, y, z) of a rotation matrix.
pub fn mat_to_quat(m: &M3) -> [f64; 4] {
    let tr = m[0] + m[4] + m[8];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [0.25 * s, (m[7] - m[5]) / s, (m[2] - m[6]) / s, (m[3] - m[1]) / s]
    } else if m[0] > m[4] && m[0] > m[8] {
        let s = (1.0 + m[0] - m[4] - m[8]).sqrt() * 2.0;
        [(m[7] - m[5]) / s, 0.25 * s, (m[1] + m[3]) / s, (m[2] + m[6]) / s]
    } else if m[4] > m[8] {
        let s = (1.0 + m[4] - m[0] - m[8]).sqrt() * 2.0;
        [(m[2] - m[6]) / s, (m[1] + m[3]) / s, 0.25 * s, (m[5] + m[7]) / s]
    } else {
        let s = (1.0 + m[8] - m[0] - m[4]).sqrt() * 2.0;
        [(m[3] - m[1]) / s, (m[2] + m[6]) / s, (m[5] + m[7]) / s, 0.25 * s]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_round_trip() {
        let q = [0.9, 0.3, -0.2, 0.1_f64];
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let m = mat_mul(&rot_z(0.7), &quat_to_mat(q.map(|v| v / n)));
        let n = quat_to_mat(mat_to_quat(&m));
        for i in 0..9 {
            assert!((m[i] - n[i]).abs() < 1e-9, "{m:?} vs {n:?}");
        }
        assert!((yaw_of(&rot_z(1.2)) - 1.2).abs() < 1e-12);
        assert!((wrap_angle(3.5) - (3.5 - std::f64::consts::TAU)).abs() < 1e-12);
    }
}
