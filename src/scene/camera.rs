//! A pinhole camera (z up) and its primary rays.

use glam::Vec3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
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
}
