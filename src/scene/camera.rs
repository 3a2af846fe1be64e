//! A pinhole camera (z up) and its primary rays.

use glam::Vec3;

/// A pinhole camera looking from `eye` at `target`, z up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// The eye.
    pub eye: Vec3,
    /// The point looked at.
    pub target: Vec3,
    /// Vertical field of view in degrees.
    pub fov_y: f32,
}

impl Camera {
    /// Looks at the centre of the box (lo, hi) from above and to the front,
    /// far enough that the whole box is in view at a square aspect.
    pub fn framing(lo: Vec3, hi: Vec3) -> Camera {
        let center = 0.5 * (lo + hi);
        let radius = (0.5 * (hi - lo).length()).max(1e-3);
        let fov_y = 40.0f32;
        let dist = radius / (0.5 * fov_y.to_radians()).sin();
        let dir = Vec3::new(1.0, -1.2, 0.8).normalize();
        Camera {
            eye: center + dist * dir,
            target: center,
            fov_y,
        }
    }

    /// This camera changed by a command-line spec: comma-separated
    /// `eye=x:y:z`, `target=x:y:z`, `fov=degrees` (any of them; the rest
    /// stay), e.g. `eye=6:-7:5,fov=35`.
    pub fn with_spec(mut self, spec: &str) -> std::result::Result<Camera, String> {
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let vec3 = |v: &str| -> std::result::Result<Vec3, String> {
                let c: Vec<f32> = v
                    .split(':')
                    .map(|x| x.parse::<f32>().ok().filter(|x| x.is_finite()))
                    .collect::<Option<_>>()
                    .ok_or_else(|| format!("{part:?}: expected x:y:z numbers"))?;
                <[f32; 3]>::try_from(c)
                    .map(Vec3::from)
                    .map_err(|_| format!("{part:?}: expected x:y:z"))
            };
            match part.split_once('=') {
                Some(("eye", v)) => self.eye = vec3(v)?,
                Some(("target", v)) => self.target = vec3(v)?,
                Some(("fov", v)) => {
                    self.fov_y = v
                        .parse::<f32>()
                        .ok()
                        .filter(|f| *f > 0.0 && *f < 180.0)
                        .ok_or_else(|| format!("{part:?}: a field of view in (0, 180) degrees"))?
                }
                _ => {
                    return Err(format!(
                        "{part:?}: expected eye=x:y:z, target=x:y:z or fov=deg"
                    ));
                }
            }
        }
        if (self.target - self.eye).length() < 1e-6 {
            return Err("the eye and the target coincide".into());
        }
        Ok(self)
    }

    /// The unit direction through the centre of pixel (x, y) of a w×h image
    /// (y down), as (origin, direction).
    pub fn ray(&self, x: u32, y: u32, w: u32, h: u32) -> (Vec3, Vec3) {
        let fwd = (self.target - self.eye).normalize();
        // Looking straight up or down: any horizontal right vector will do.
        let right = fwd.cross(Vec3::Z).try_normalize().unwrap_or(Vec3::X);
        let up = right.cross(fwd);
        let t = (0.5 * self.fov_y.to_radians()).tan();
        let aspect = w as f32 / h.max(1) as f32;
        let sx = (2.0 * (x as f32 + 0.5) / w as f32 - 1.0) * t * aspect;
        let sy = (1.0 - 2.0 * (y as f32 + 0.5) / h as f32) * t;
        (self.eye, (fwd + sx * right + sy * up).normalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_ray_hits_the_target_and_corners_spread() {
        let c = Camera::framing(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 2.0));
        let (o, d) = c.ray(50, 50, 101, 101);
        let to_target = (c.target - o).normalize();
        assert!(d.dot(to_target) > 0.99999);
        let (_, top) = c.ray(50, 0, 101, 101);
        let (_, bottom) = c.ray(50, 100, 101, 101);
        assert!(top.z > bottom.z, "y runs down the image");
        let half = top.angle_between(bottom).to_degrees() / 2.0;
        assert!((half - 20.0 * 100.0 / 101.0).abs() < 0.5, "{half}");
    }

    #[test]
    fn camera_specs_change_what_they_name() {
        let c = Camera::framing(Vec3::ZERO, Vec3::ONE);
        let d = c.with_spec("eye=1:2:3, fov=30").unwrap();
        assert_eq!(
            (d.eye, d.target, d.fov_y),
            (Vec3::new(1.0, 2.0, 3.0), c.target, 30.0)
        );
        for bad in ["eye=1:2", "fov=200", "zoom=2", "target=a:b:c"] {
            assert!(c.with_spec(bad).is_err(), "{bad}");
        }
        let t = c.target;
        assert!(
            c.with_spec(&format!("eye={}:{}:{}", t.x, t.y, t.z))
                .is_err()
        );
    }
}
