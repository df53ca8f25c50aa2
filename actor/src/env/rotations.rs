//! Quaternion and Euler-angle conversions with the conventions of the Adroit
//! envs (`gymnasium_robotics.utils.rotations`, itself D4RL's `quatmath`): quaternions
//! are (w, x, y, z); Euler angles are the ones those functions return.

/// `quat2euler(q) = mat2euler(quat2mat(q))`, term by term as the reference.
pub fn quat_to_euler(quat: [f64; 4]) -> [f64; 3] {
    mat_to_euler(quat_to_mat(quat))
}

fn quat_to_mat([w, x, y, z]: [f64; 4]) -> [[f64; 3]; 3] {
    let nq = w * w + x * x + y * y + z * z;
    if nq <= f64::EPSILON {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let s = 2.0 / nq;
    let (xs, ys, zs) = (x * s, y * s, z * s);
    let (wx, wy, wz) = (w * xs, w * ys, w * zs);
    let (xx, xy, xz) = (x * xs, x * ys, x * zs);
    let (yy, yz, zz) = (y * ys, y * zs, z * zs);
    [
        [1.0 - (yy + zz), xy - wz, xz + wy],
        [xy + wz, 1.0 - (xx + zz), yz - wx],
        [xz - wy, yz + wx, 1.0 - (xx + yy)],
    ]
}

fn mat_to_euler(m: [[f64; 3]; 3]) -> [f64; 3] {
    let cy = (m[2][2] * m[2][2] + m[1][2] * m[1][2]).sqrt();
    if cy > 4.0 * f64::EPSILON {
        [
            -m[1][2].atan2(m[2][2]),
            -(-m[0][2]).atan2(cy),
            -m[0][1].atan2(m[0][0]),
        ]
    } else {
        [0.0, -(-m[0][2]).atan2(cy), -(-m[1][0]).atan2(m[1][1])]
    }
}

/// `euler2quat(e)`, term by term as the reference.
pub fn euler_to_quat(euler: [f64; 3]) -> [f64; 4] {
    let (ai, aj, ak) = (euler[2] / 2.0, -euler[1] / 2.0, euler[0] / 2.0);
    let (si, sj, sk) = (ai.sin(), aj.sin(), ak.sin());
    let (ci, cj, ck) = (ai.cos(), aj.cos(), ak.cos());
    let (cc, cs) = (ci * ck, ci * sk);
    let (sc, ss) = (si * ck, si * sk);
    [
        cj * cc + sj * ss,
        cj * cs - sj * sc,
        -(cj * ss + sj * cc),
        cj * sc - sj * cs,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trip() {
        for euler in [[0.3, -0.7, 0.0], [-1.0, 1.0, 0.0], [0.1, 0.2, 0.3]] {
            let back = quat_to_euler(euler_to_quat(euler));
            for (a, b) in euler.iter().zip(back) {
                assert!((a - b).abs() < 1e-12, "{euler:?} -> {back:?}");
            }
        }
        assert_eq!(euler_to_quat([0.0; 3]), [1.0, 0.0, -0.0, 0.0]);
    }
}
