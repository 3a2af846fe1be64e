//! The 6D rotation representation of Zhou et al. 2019, the rotation net's input.
//!
//! Convention (fixed here and tested): a rotation matrix is `[[f32; 3]; 3]`
//! indexed `m[row][col]`, acting on column vectors (v' = M v). Its 6D code is
//! its first two **columns**, column 0 then column 1:
//! `[m00, m10, m20, m01, m11, m21]`. Decoding is Gram–Schmidt:
//! b1 = N(a1), b2 = N(a2 − (b1·a2) b1), b3 = b1 × b2, the columns of M.

/// A rotation matrix, row-major.
pub type Mat3 = [[f32; 3]; 3];

/// The 6D representation of `m`: its first two columns.
pub fn to_r6(m: &Mat3) -> [f32; 6] {
    [m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalize(a: [f32; 3]) -> Option<[f32; 3]> {
    let l = dot(a, a).sqrt();
    (l > 1e-12 && l.is_finite()).then(|| [a[0] / l, a[1] / l, a[2] / l])
}

/// Gram–Schmidt decoding; `None` when the two columns are (nearly) parallel
/// or zero, i.e. encode no rotation.
pub fn from_r6(r: &[f32; 6]) -> Option<Mat3> {
    let b1 = normalize([r[0], r[1], r[2]])?;
    let a2 = [r[3], r[4], r[5]];
    let d = dot(b1, a2);
    let b2 = normalize([a2[0] - d * b1[0], a2[1] - d * b1[1], a2[2] - d * b1[2]])?;
    let b3 = [
        b1[1] * b2[2] - b1[2] * b2[1],
        b1[2] * b2[0] - b1[0] * b2[2],
        b1[0] * b2[1] - b1[1] * b2[0],
    ];
    Some([
        [b1[0], b2[0], b3[0]],
        [b1[1], b2[1], b3[1]],
        [b1[2], b2[2], b3[2]],
    ])
}

/// Rotation by `angle` radians about the unit `axis` (Rodrigues).
pub fn axis_angle(axis: [f32; 3], angle: f32) -> Mat3 {
    let [x, y, z] = normalize(axis).unwrap_or([0.0, 0.0, 1.0]);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

/// `m · v`.
pub fn apply(m: &Mat3, v: [f32; 3]) -> [f32; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r6_is_the_first_two_columns_and_round_trips() {
        let m = axis_angle([1.0, 2.0, 3.0], 0.7);
        let r = to_r6(&m);
        // Column 0 is M applied to e_x.
        let ex = apply(&m, [1.0, 0.0, 0.0]);
        assert_eq!(&r[..3], &ex);
        assert_eq!(&r[3..], &apply(&m, [0.0, 1.0, 0.0]));
        let back = from_r6(&r).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                assert!((back[i][j] - m[i][j]).abs() < 1e-6, "{back:?} vs {m:?}");
            }
        }
        // A scaled, skewed code decodes to the same rotation.
        let skew = [
            r[0] * 3.0,
            r[1] * 3.0,
            r[2] * 3.0,
            r[3] + 0.5 * r[0],
            r[4] + 0.5 * r[1],
            r[5] + 0.5 * r[2],
        ];
        let back = from_r6(&skew).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                assert!((back[i][j] - m[i][j]).abs() < 1e-5);
            }
        }
        assert!(
            from_r6(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).is_none(),
            "parallel columns"
        );
    }
}
